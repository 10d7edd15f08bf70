"""Loaded before every test module: the hypothesis profile (tests/hypothesis_profiles.py) and the real stderr."""
from __future__ import annotations

import os

import hypothesis_profiles
import pytest


def pytest_configure(config):
    # pytest has loaded the conftests and suspended its capture here, so fd 2 is the terminal (or CI's log):
    # a hung-test dump written there is seen even though the process then exits (tests/hw/conftest.py)
    if hypothesis_profiles.REAL_STDERR is None:
        hypothesis_profiles.REAL_STDERR = os.dup(2)


def pytest_report_header(config):
    return f"hypothesis profile {hypothesis_profiles.PROFILE!r}: x{hypothesis_profiles.scale()} examples " \
           f"(HYPOTHESIS_PROFILE=ci|thorough)"


@pytest.fixture(autouse=True)
def _own_runs_and_profiles(tmp_path_factory, monkeypatch):
    """Each test writes runs and profiles under its own temporary folder, never into the checkout's runs/:
    two CI shards run side by side (.ci/run), and a timestamped run folder must not be shared."""
    home = tmp_path_factory.mktemp("home")
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(home / "runs"))
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(home / "calibration"))
