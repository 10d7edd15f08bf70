"""SIGTERM ends train and finetune as it ends play: status 130 and a 'stopped by interrupted' line (cli/endings.py)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from click.testing import CliRunner

from tracker_lite.cli import main

EXIT_INTERRUPTED = 130       # README "Exit statuses", written out: the test must not borrow the code's constant


def _env(root):
    return {**os.environ, "TRACKER_LITE_CALIBRATION_DIR": str(root / "calibration"),
            "TRACKER_LITE_RUNS": str(root / "runs"), "OPENBLAS_NUM_THREADS": "1"}


def _sigterm_once(args, env, marker: str, timeout_s: float = 240.0):
    """Start the CLI, wait for `marker` on stderr, send SIGTERM; (status, stdout, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "tracker_lite.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    seen, t0 = [], time.monotonic()
    try:
        for line in proc.stderr:
            seen.append(line)
            if marker in line:
                break
            assert time.monotonic() - t0 < timeout_s, "".join(seen)
        else:
            pytest.fail("the command ended before the marker:\n" + "".join(seen))
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return proc.returncode, out, "".join(seen) + err


def test_sigterm_during_train_exits_130_with_the_steps(tmp_path):
    run = tmp_path / "runs" / "t"
    code, out, err = _sigterm_once(["train", "--preset", "tiny", "--steps", "100000", "--run-dir", str(run),
                                    "--set", "train.eval_every=0"], _env(tmp_path), "step ")
    assert code == EXIT_INTERRUPTED, err
    assert "stopped by interrupted after " in out and " of 100000 steps" in out, out
    assert "Error" not in err and "Traceback" not in err, err
    assert list((run / "checkpoints").glob("ckpt-*.npz"))


def test_sigterm_during_finetune_exits_130_and_keeps_the_run(tmp_path):
    env = _env(tmp_path)
    res = CliRunner().invoke(main, ["calibrate", "--user", "erin", "--participant", "p2", "--yes"], env=env)
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, ["train", "--user", "erin", "--preset", "finger+tiny", "--set", "train.eval_every=0"],
                             env=env)
    assert res.exit_code == 0, res.output
    code, out, err = _sigterm_once(["finetune", "--user", "erin", "--preset", "finetune+tiny", "--steps", "100000",
                                    "--limit-steps", "20", "--eval-repeats", "1"], env, "resumed at ")
    assert code == EXIT_INTERRUPTED, err
    assert "stopped by interrupted after " in out and " of 100000 steps during training" in out, out
    assert "keeps the data and a checkpoint" in out and "Error" not in err, err
    (new,) = list((tmp_path / "runs" / "erin").glob("finetune-*"))
    assert len(list((new / "checkpoints").glob("ckpt-*.npz"))) >= 1 and not (new / "finetune.json").exists()
