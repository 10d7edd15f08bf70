"""A --user run logs its frame, and on the simulator its reported MSE is the true one (within the sensor's noise).

The friction participant pf is where a one-sided rest would invent an offset of several degrees; with the rest
band, the frame is right and the measured angle's MSE matches the noise-free angle's."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.resources import user_path

SLOW = str(user_path("trajectories/slow.csv"))
NOISE_DEG = 0.5                                  # the finger preset's IMU white noise


def _episode(out):
    lines = (out / "episode.csv").read_text().splitlines()
    comments = [r for r in lines if r.startswith("#")]
    rows = [r.split(",") for r in lines if not r.startswith("#")]
    head = rows[0]
    col = {k: head.index(k) for k in ("target_deg", "angle_deg", "true_angle_deg")}
    data = np.array([[float(r[c]) for c in col.values()] for r in rows[2:]])     # steps 1.. (an action reached them)
    return comments, {k: data[:, i] for i, k in enumerate(col)}


def _play(user):
    res = CliRunner().invoke(main, ["play", SLOW, "--user", user, "--controller", "pid", "--preset", "finger"])
    assert res.exit_code == 0, res.output
    return res


def test_play_user_on_the_friction_participant_reports_the_true_mse(dirs):
    cal, runs = dirs
    res = CliRunner().invoke(main, ["calibrate", "--user", "hp", "--participant", "pf", "--yes", "--max-kpa", "300"])
    assert res.exit_code == 0, res.output
    res = _play("hp")
    (out,) = list((runs / "hp").glob("play-*"))
    comments, ep = _episode(out)
    reported = float(np.mean((ep["angle_deg"] - ep["target_deg"]) ** 2))
    true = float(np.mean((ep["true_angle_deg"] - ep["target_deg"]) ** 2))
    # white noise adds sigma^2 to the measured MSE; the rest is the frame (and the glove's slow drift)
    assert abs(reported - true - NOISE_DEG ** 2) < 0.75, (reported, true)
    summary = json.loads((out / "summary.json").read_text())
    assert abs(summary["true_angle_mse"] - true) < 1e-3 and abs(summary["mse"] - reported) < 1e-3   # CSV: 4 decimals
    assert f"true-angle MSE {summary['true_angle_mse']:.2f}" in res.stdout
    # the frame it ran in: config.json and the episode log's header
    prof = json.loads((cal / "hp.json").read_text())
    env = json.loads((out / "config.json").read_text())["env"]
    assert env["zero_offset_deg"] == prof["zero_offset_deg"] and "calibration/hp.json" in env["zero_offset_source"]
    assert comments and comments[0].startswith("# frame: user hp, zero offset") and "rest band" in comments[0]
    assert summary["frame"]["zero_offset_deg"] == prof["zero_offset_deg"]

    # the same check catches a wrong frame: a one-sided rest's 3 deg "offset" makes the two disagree
    prof["zero_offset_deg"] += 3.0
    (cal / "hp.json").write_text(json.dumps(prof))
    _play("hp")
    latest = sorted((runs / "hp").glob("play-*"))[-1]
    _, ep = _episode(latest)
    reported = float(np.mean((ep["angle_deg"] - ep["target_deg"]) ** 2))
    true = float(np.mean((ep["true_angle_deg"] - ep["target_deg"]) ** 2))
    assert abs(reported - true - NOISE_DEG ** 2) > 3.0, (reported, true)
