"""Bad input at the command line: one error line saying what is wrong, a non-zero status, never a traceback."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config, to_dict

# click prints these two hint lines above a usage error's message; they are not error lines
HINTS = ("Usage: ", "Try 'tracker-lite ")

# (argv, what the error line must say, exit status); RUN is a run folder whose config.json holds a NaN
BAD = [
    (["train", "--preset", "tiny", "--port", "/dev/nonexistent"], "no serial device at /dev/nonexistent", 1),
    (["train", "--preset", "tiny", "--realtime", "--port", "/dev/null"], "cannot open /dev/null", 1),
    (["train", "--set", "train.steps=-5"], "train.steps=-5: must be >= 0", 2),
    (["train", "--steps", "-5"], "'--steps': -5 is not in the range x>=1", 2),
    (["train", "--steps", "0"], "'--steps': 0 is not in the range x>=1", 2),
    (["train", "--minutes", "-1"], "'--minutes': -1.0 is not in the range x>0", 2),
    (["train", "--preset", "debug", "--steps", "800"],
     "800 env steps train nothing: the debug preset collects 800 prefill steps before its first update, then 0.5 "
     "updates per env step; give --steps 802 or more (the preset's own is 2000)", 2),
    (["train", "--preset", "debug", "--set", "train.steps=0"], "give --steps 802 or more", 2),
    (["train", "--preset", "debug", "--set", "train.train_ratio=0"], "the run would never update", 2),
    (["train", "--set", "train.seed=-1"], "train.seed=-1: must be >= 0", 2),
    (["train", "--set", "model.kl_balance=nan"], "expected a finite number", 2),
    (["train", "--set", "train.train_ratio=inf"], "expected a finite number", 2),
    (["train", "--set", "env.reattach_seed=-2"], "must be -1 (no re-attachment) or a seed >= 0", 2),
    (["train", "--set", "train.keep_checkpoints=0"], "train.keep_checkpoints=0: must be >= 1", 2),
    (["train", "--set", "nosuch.key=1"], "unknown config section 'nosuch'", 2),
    (["train", "--set", "train.nosuch=1"], "unknown config key 'train.nosuch'", 2),
    (["train", "--preset", "nosuch"], "unknown preset 'nosuch'", 2),
    (["train", "--set", "env.participant=bogus"], "unknown participant 'bogus'", 1),
    (["train", "--resume", "--run-dir", "RUN"], "train.train_ratio=nan: must be a finite number", 1),
    (["play", "missing.csv"], "missing.csv: no such file", 2),
    (["play", "trajectories/slow.csv"], "pass --from-run RUN_DIR", 1),
    (["play", "bad.csv", "--controller", "pid"], "bad.csv", 1),
    (["play", "trajectories/slow.csv", "--controller", "pid", "--port", "/dev/nonexistent"],
     "no serial device at /dev/nonexistent", 1),
    (["play", "trajectories/slow.csv", "--controller", "pid", "--set", "env.p_limit_kpa=-1"],
     "env.p_limit_kpa=-1.0: must be >= 0", 2),
    (["eval", "--suite", "manip", "--controller", "pid", "--port", "/dev/nonexistent"],
     "no serial device at /dev/nonexistent", 1),
    (["eval", "--suite", "manip", "--controller", "nosuch"], "unknown controller 'nosuch'", 1),
    (["eval"], "give --suite manip|finger", 2),
    (["calibrate", "--user", "../x", "--yes"], "user name '../x' may only hold", 2),
    (["bench", "--set", "model.deter=0"], "model.deter", 2),
    (["bench", "--updates", "0"], "'--updates': 0 is not in the range x>=1", 2),
    (["bench", "--updates", "-1"], "'--updates': -1 is not in the range x>=1", 2),
]


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path / "runs"))
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(tmp_path / "calibration"))
    (tmp_path / "bad.csv").write_text("t_s,mcp_deg\n0,nan\n0.1,2\n")
    d = to_dict(make_config("tiny"))
    d["train"]["train_ratio"] = float("nan")                      # json writes NaN, Python reads it back
    (tmp_path / "RUN").mkdir()
    (tmp_path / "RUN" / "config.json").write_text(json.dumps(d))
    return tmp_path


@pytest.mark.parametrize("argv,says,status", BAD, ids=[" ".join(b[0]) for b in BAD])
def test_bad_input_is_one_line_and_a_status(here, argv, says, status):
    res = CliRunner().invoke(main, argv, prog_name="tracker-lite")
    assert isinstance(res.exception, SystemExit), f"uncaught {res.exception!r}"        # no traceback
    assert res.exit_code == status, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith(HINTS)
             and not ln.startswith(("training ", "PID gains: "))]  # train's start line, the PID's gains come first
    assert len(lines) == 1, res.output
    assert lines[0].startswith("Error: ") and says in lines[0], lines[0]
    if argv[0] == "train" and "RUN" not in argv:
        runs = here / "runs"
        assert not runs.exists() or not any(runs.iterdir()), "a failed train left a run folder behind"
