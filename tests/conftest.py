"""Loaded before every test module: the hypothesis profile (tests/hypothesis_profiles.py) and the real stderr."""
from __future__ import annotations

import os

import hypothesis_profiles


def pytest_configure(config):
    # pytest has loaded the conftests and suspended its capture here, so fd 2 is the terminal (or CI's log):
    # a hung-test dump written there is seen even though the process then exits (tests/hw/conftest.py)
    if hypothesis_profiles.REAL_STDERR is None:
        hypothesis_profiles.REAL_STDERR = os.dup(2)


def pytest_report_header(config):
    return f"hypothesis profile {hypothesis_profiles.PROFILE!r}: x{hypothesis_profiles.scale()} examples " \
           f"(HYPOTHESIS_PROFILE=ci|thorough)"
