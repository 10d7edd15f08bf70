"""kill -9 in the middle of a threaded run, then `train --resume`: nothing completed is lost."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time

from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import PRESETS
from tracker_lite.files import load_npz

CHILD = "from tracker_lite.cli import main; main()"
PRESET = "tiny" if "tiny" in PRESETS else "debug"      # the smallest preset: mechanics, not learning


def rec_removed(out: str) -> int:
    return int(re.search(r"(\d+) leftover temp file\(s\) removed", out).group(1))


def learner_gone(pid: int) -> bool:
    """True once `pid` no longer runs (ended, or a zombie nobody has reaped yet)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except FileNotFoundError:
        return True


def wait_for(pred, timeout, proc):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        if proc.poll() is not None:
            raise AssertionError(f"the child exited early: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.05)
    return False


def test_sigkill_mid_run_then_resume_loses_no_completed_chunk(tmp_path):
    run = tmp_path / "run"
    args = ["train", "--preset", PRESET, "--realtime", "--speed", "25", "--steps", "100000", "--run-dir", str(run),
            "--set", "train.checkpoint_every=150", "--set", "train.snapshot_every_s=0.2", "--set", "train.eval_every=0"]
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", CHILD, *args], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        ckpts = lambda: list((run / "checkpoints").glob("ckpt-*.json"))
        chunks = lambda: list((run / "episodes").glob("*.npz"))
        assert wait_for(lambda: len(ckpts()) >= 2 and len(chunks()) >= 5, 40, proc), "no checkpoint in time"
        time.sleep(0.37)                                   # somewhere mid-episode, mid-chunk
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    # the learner, a process of its own, notices its collector has gone and ends by itself: what the kill left
    # is what is on disk once it has
    learner = os.read(proc.stderr.fileno(), 1 << 16).decode(errors="replace")
    m = re.search(r"learner process: pid (\d+)", learner)
    assert m, learner[-400:]
    end = time.monotonic() + 20
    while not learner_gone(int(m.group(1))) and time.monotonic() < end:
        time.sleep(0.05)
    assert learner_gone(int(m.group(1))), "the orphaned learner did not end within 20 s"

    # what the killed run left: every chunk file is complete (atomic rename), none half-written
    at_kill = {p.name: len(load_npz(p)["obs"]) for p in (run / "episodes").glob("*.npz")}
    assert at_kill
    ckpt_steps = max(json.loads(p.read_text())["env_steps"] for p in (run / "checkpoints").glob("ckpt-*.json"))
    updates_at_kill = max(json.loads(p.read_text())["updates"] for p in (run / "checkpoints").glob("ckpt-*.json"))
    # a write the kill interrupted leaves a temp file; plant one (truncated) so the resume must meet it
    (run / "episodes" / ".20261213T000000-half-100.npz.x1y2.tmp").write_bytes(b"PK\x03\x04 truncated")
    with open(run / "metrics.jsonl", "a") as f:                # and a metrics line cut off mid-append
        f.write('{"step": 12, "upda')

    res = CliRunner().invoke(main, ["train", "--resume", "--run-dir", str(run), "--realtime", "--speed", "25",
                                    "--minutes", "0.04"])
    assert res.exit_code == 0, res.output
    out = res.output
    assert "recovered: checkpoint at" in out, out
    # the planted temp file, and any the kill really left mid-write (e.g. .snapshot.npz.*.tmp), are removed
    assert "removed half-written episodes/.20261213T000000-half-100.npz.x1y2.tmp" in out, out
    assert rec_removed(out) >= 1
    assert "0 damaged file(s) skipped" in out, out
    summary = json.loads((run / "summary.json").read_text())
    rec = summary["recovered"]
    assert rec["chunks"] == len(at_kill) and rec["damaged_skipped"] == []
    assert rec["replay_rows"] == sum(at_kill.values())
    # the checkpoint may count steps still in the collector's unfinished chunk: at most one chunk is lost
    chunk_len = json.loads((run / "config.json").read_text())["train"]["chunk_len"]
    assert rec["checkpoint_env_steps"] == ckpt_steps and rec["replay_env_steps"] >= ckpt_steps - chunk_len
    # every chunk completed before the kill is still there, and loads
    after = {p.name: len(load_npz(p)["obs"]) for p in (run / "episodes").glob("*.npz")}
    assert all(after.get(name) == n for name, n in at_kill.items())
    assert not list(run.rglob("*.tmp"))
    assert "cut the half-written last line of metrics.jsonl" in out
    assert all(json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines())
    # training continued: more data, more updates than at the kill
    assert len(after) > len(at_kill)
    assert summary["updates"] > updates_at_kill and summary["env_steps"] > rec["replay_env_steps"]
