"""CLI: play and eval end to end on the simulator, kept short through options."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.task.trajectory import from_angles, save_csv


@pytest.fixture
def short_csv(tmp_path):
    a = 5.0 + 10.0 * np.sin(np.arange(30) * 0.2)
    return save_csv(from_angles("short", a, comment="test trajectory"), tmp_path / "short.csv")


def test_play_writes_run_dir_and_prints_mse(tmp_path, short_csv):
    out = tmp_path / "run"
    res = CliRunner().invoke(main, ["play", str(short_csv), "--controller", "pid", "--run-dir", str(out), "--seed", "1"])
    assert res.exit_code == 0, res.output
    assert "MSE" in res.stdout and "deg^2" in res.stdout
    for f in ("config.json", "episode.csv", "episode.svg", "summary.json"):
        assert (out / f).is_file(), f
    summary = json.loads((out / "summary.json").read_text())
    assert f"MSE {summary['mse']:.2f}" in res.stdout and summary["steps"] == 30
    header = (out / "episode.csv").read_text().splitlines()[0].split(",")
    assert {"target_deg", "angle_deg", "true_angle_deg", "p1_kpa", "u1_kpa"} <= set(header)
    assert json.loads((out / "config.json").read_text())["env"]["preset"] == "manip"


def test_play_default_run_dir_under_runs_root(tmp_path, short_csv, monkeypatch):
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path / "runs"))
    res = CliRunner().invoke(main, ["play", str(short_csv), "--controller", "pid"])
    assert res.exit_code == 0, res.output
    runs = list((tmp_path / "runs").glob("play-*"))
    assert len(runs) == 1 and (runs[0] / "episode.svg").is_file()


def test_play_checks_csv_against_env_range(tmp_path):
    p = tmp_path / "low.csv"
    p.write_text("t_s,mcp_deg\n0,5\n0.1,-10\n")
    res = CliRunner().invoke(main, ["play", str(p), "--preset", "finger", "--controller", "pid", "--run-dir", str(tmp_path / "r")])
    assert res.exit_code != 0
    assert "row 3, column 2 (mcp_deg): angle -10 deg outside the allowed range [0, 40]" in res.output


def test_play_unknown_controller(tmp_path, short_csv):
    res = CliRunner().invoke(main, ["play", str(short_csv), "--controller", "nope", "--run-dir", str(tmp_path / "r")])
    assert res.exit_code != 0 and "unknown controller 'nope'" in res.output


def test_eval_table_and_json(tmp_path):
    args = ["eval", "--suite", "manip", "--controller", "pid", "--only", "08_sine_slow", "--only", "06_step_minus5",
            "--limit-steps", "40"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "| MSE [deg^2] | pid |" in res.stdout and "| 06_step_minus5 |" in res.stdout
    assert "**mean +/- std**" in res.stdout
    (tmp_path / "ev").mkdir()
    res = CliRunner().invoke(main, args + ["--json", "--run-dir", str(tmp_path / "ev")])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    mses = [r["mse"] for r in d["trajectories"]]
    assert [r["name"] for r in d["trajectories"]] == ["06_step_minus5", "08_sine_slow"]
    assert d["mean"] == pytest.approx(np.mean(mses)) and d["std"] == pytest.approx(np.std(mses))
    assert d["env_preset"] == "manip" and all(r["steps"] == 40 for r in d["trajectories"])
    assert (tmp_path / "ev" / "eval-manip" / "08_sine_slow.svg").is_file()
    assert (tmp_path / "ev" / "eval-manip" / "config.json").is_file() and not (tmp_path / "ev" / "config.json").exists()


def test_eval_finger_suite_uses_finger_preset():
    res = CliRunner().invoke(main, ["eval", "--suite", "finger", "--controller", "pid", "--limit-steps", "20", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    assert d["env_preset"] == "finger" and d["participant"] == "p1"
    assert [r["name"] for r in d["trajectories"]] == ["slow", "faster", "fast", "step"]


def test_eval_unknown_trajectory():
    res = CliRunner().invoke(main, ["eval", "--suite", "finger", "--only", "nope", "--controller", "pid"])
    assert res.exit_code != 0 and "has no trajectory" in res.output
