"""Which policy play and eval run: never another person's by recency, always said and recorded."""
from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config, save_config, with_overrides
from tracker_lite.model.agent import Agent
from tracker_lite.run.controllers import is_learned
from tracker_lite.run.policy import SNAPSHOT, latest_run, save_snapshot
from tracker_lite.task.trajectory import from_angles, save_csv


def _fake_run(run_dir, user: str = "", age_s: float = 0.0):
    """A run directory with an untrained debug snapshot, belonging to `user` ("" none), written `age_s` ago."""
    cfg = make_config("debug")
    if user:
        cfg = with_overrides(cfg, {"env.user": user})
    save_config(cfg, run_dir)
    save_snapshot(Agent(cfg, seed=0), run_dir / SNAPSHOT, version=1, env_steps=0)
    t = time.time() - age_s
    os.utime(run_dir / SNAPSHOT, (t, t))
    return run_dir


@pytest.fixture
def runs(tmp_path, monkeypatch):
    root = tmp_path / "runs"
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(root))
    return root


@pytest.fixture
def short_csv(tmp_path):
    return save_csv(from_angles("short", 5.0 + 5.0 * np.sin(np.arange(6) * 0.3)), tmp_path / "short.csv")


def test_latest_run_never_picks_a_users_run_without_that_user(runs):
    mine = _fake_run(runs / "train-old", age_s=100)
    alice = _fake_run(runs / "alice" / "train-new", user="alice")
    assert latest_run(runs) == mine                 # alice's is newer but hers
    assert latest_run(runs, "alice") == alice
    assert latest_run(runs, "bob") is None
    assert is_learned("policy") and not is_learned("pid") and not is_learned("pid-zn") and not is_learned("nope")


def test_play_without_user_loads_the_run_of_no_user_and_records_it(runs, short_csv, tmp_path):
    mine = _fake_run(runs / "train-old", age_s=100)
    _fake_run(runs / "alice" / "train-new", user="alice")
    out = tmp_path / "play"
    res = CliRunner().invoke(main, ["play", str(short_csv), "--preset", "debug", "--run-dir", str(out)])
    assert res.exit_code == 0, res.output
    assert f"policy: policy from {mine}" in res.stderr and "alice" not in res.output
    assert json.loads((out / "summary.json").read_text())["policy_run"] == str(mine)


def test_play_refuses_when_only_a_users_run_exists(runs, short_csv, tmp_path):
    _fake_run(runs / "alice" / "train-new", user="alice")
    res = CliRunner().invoke(main, ["play", str(short_csv), "--preset", "debug", "--run-dir", str(tmp_path / "p")])
    assert res.exit_code == 1 and "no trained policy that belongs to no user" in res.output, res.output
    assert "--from-run RUN_DIR" in res.output and "--user NAME" in res.output


def test_a_learned_controller_on_a_rig_needs_user_or_from_run(runs, short_csv, tmp_path):
    _fake_run(runs / "train-old")
    for args in (["play", str(short_csv)], ["eval", "--suite", "manip"]):
        res = CliRunner().invoke(main, args + ["--port", str(tmp_path / "no-such-port")])
        assert res.exit_code == 2, res.output
        assert "on a rig (--port)" in res.output and "--user NAME" in res.output and "--from-run" in res.output
    res = CliRunner().invoke(main, ["play", str(short_csv), "--controller", "pid", "--port", str(tmp_path / "nope")])
    assert "on a rig (--port)" not in res.output        # a fixed controller needs no run


def test_eval_prints_and_records_the_run_loaded(runs, tmp_path):
    mine = _fake_run(runs / "train-old", age_s=100)
    _fake_run(runs / "alice" / "train-new", user="alice")
    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--preset", "debug", "--only", "08_sine_slow",
                                    "--limit-steps", "5", "--no-baseline", "--json"])
    assert res.exit_code == 0, res.output
    assert f"policy: policy from {mine}" in res.stderr
    assert json.loads(res.stdout)["policy_run"] == str(mine)
    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--preset", "debug", "--only", "08_sine_slow",
                                    "--limit-steps", "5", "--no-baseline", "--run-dir", str(mine)])
    assert res.exit_code == 0, res.output
    assert json.loads((mine / "eval-manip" / "results.json").read_text())["policy_run"] == str(mine)
