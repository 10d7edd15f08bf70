"""Hypothesis profiles, chosen with HYPOTHESIS_PROFILE (tests/conftest.py loads one before any test module).

  ci        the default: each test's own example count, derandomized so that a CI failure reproduces
  thorough  10x every count, random seeds (a new draw each run): HYPOTHESIS_PROFILE=thorough python -m pytest ...

A test that needs a count of its own writes `max_examples=examples(20)`: 20 under ci, 200 under thorough.
Time limits of tests that run hypothesis loops scale the same way (`scale()`).
"""
from __future__ import annotations

import os

from hypothesis import settings

CI, THOROUGH = "ci", "thorough"
SCALE = {CI: 1, THOROUGH: 10}
DEFAULT_EXAMPLES = 100               # hypothesis's own default, for tests that do not set a count

settings.register_profile(CI, max_examples=DEFAULT_EXAMPLES, derandomize=True, deadline=None, print_blob=True)
settings.register_profile(THOROUGH, max_examples=DEFAULT_EXAMPLES * SCALE[THOROUGH], derandomize=False,
                          deadline=None, print_blob=True)

PROFILE = os.environ.get("HYPOTHESIS_PROFILE", CI)
if PROFILE not in SCALE:
    raise SystemExit(f"HYPOTHESIS_PROFILE={PROFILE!r}: choose {' or '.join(SCALE)}")
settings.load_profile(PROFILE)

REAL_STDERR: int | None = None       # the terminal's stderr (a dup of fd 2 before pytest captures it), see conftest


def scale() -> int:
    """How many times today's counts the profile runs: 1 (ci) or 10 (thorough)."""
    return SCALE[PROFILE]


def examples(n: int) -> int:
    """A test's example count under the loaded profile."""
    return n * scale()
