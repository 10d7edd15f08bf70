"""Shared fixtures: a valid profile dict, tmp calibration/runs folders."""
import pytest

from tracker_lite.users.profile import FORMAT, VERSION


@pytest.fixture
def dirs(tmp_path, monkeypatch):
    """tmp calibration/ and runs/ roots (the env vars the library and CLI read)."""
    cal, runs = tmp_path / "calibration", tmp_path / "runs"
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(cal))
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(runs))
    return cal, runs


def _good_profile(user: str = "alice") -> dict:
    """A hand-written valid profile (what calibrate writes, minus most of the measurement detail)."""
    ramp = {"command_kpa": [0.0, 150.0, 300.0], "pressure_kpa": [0.1, 149.0, 299.5], "angle_deg": [20.0, 30.0, 45.0]}
    return {"format": FORMAT, "version": VERSION, "user": user, "created_at": "2026-12-13T08:00:00Z",
            "updated_at": "2026-12-13T08:00:00Z", "joint": "mcp",
            "rig": {"kind": "simulator", "preset": "finger", "participant": "p1", "reattach_seed": -1},
            "rest_angle_deg": 20.0, "zero_offset_deg": 0.5, "reachable_range_deg": [-20.0, 45.0],
            "p_limit_kpa": [300.0, 300.0], "device_ceiling_kpa": 500.0, "hysteresis_deg": [5.0, 6.0],
            "measured": {"ramps": [{"muscle": "flexor", "up": ramp, "down": {k: list(v) for k, v in ramp.items()}}]}, "history": []}


@pytest.fixture
def good_profile():
    """Factory of valid profile dicts: good_profile(user="alice")."""
    return _good_profile
