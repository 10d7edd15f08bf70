"""The learner in its own process: snapshots through the run directory, and kill -9 of either process."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from tracker_lite.config import PRESETS, make_config
from tracker_lite.files import load_npz
from tracker_lite.model.agent import Agent
from tracker_lite.run.collector import Handoff
from tracker_lite.run.driver import training_trajectories
from tracker_lite.run.learner_proc import DiskReplay, SnapshotWatcher
from tracker_lite.run.policy import save_snapshot
from tracker_lite.run.replay import KEYS, Replay
from tracker_lite.run.runtime import Runtime, ThreadFailed

PRESET = "tiny" if "tiny" in PRESETS else "debug"
CHILD = "from tracker_lite.cli import main; main()"


def cfg_for(**over):
    base = {"train.steps": 1000, "train.snapshot_every_s": 0.1, "train.eval_every": 0, "train.prefill_steps": 200,
            "train.train_ratio": 0.1, "env.episode_steps": 100, "train.pretrain_updates": 5,
            "train.checkpoint_every": 200, "train.report_every_s": 0.2}
    base.update(over)
    return make_config(PRESET, {k: str(v) for k, v in base.items()})


def disk_rows(run_dir):
    chunks = [load_npz(p) for p in sorted((run_dir / "episodes").glob("*.npz"))]
    return sum(len(c["obs"]) for c in chunks), sum(int(c["is_first"].sum()) for c in chunks)


def gone(pid: int) -> bool:
    """True once `pid` no longer runs (ended, or a zombie nobody has reaped yet)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except FileNotFoundError:
        return True


def test_the_learner_trains_in_another_process_and_its_snapshots_reach_the_collector(tmp_path):
    lines = []
    rt = Runtime(cfg_for(), tmp_path, speed=50.0, eval_limit_steps=10, log=lines.append)
    summary = rt.run()
    pid = int(re.search(r"learner process: pid (\d+)", "\n".join(lines)).group(1))
    assert pid != os.getpid() and rt.learner.pid == pid and not rt.learner.is_alive()
    assert summary["updates"] > 0 and rt.agent.updates == summary["updates"]   # the learner's final checkpoint
    assert rt.handoff.published >= 1 and rt.shared.swaps >= 1          # loaded from snapshot.npz by the watcher
    assert rt.collector.policy is not None and rt.handoff.latest[0] <= summary["updates"]
    rows, firsts = disk_rows(tmp_path)
    assert rows - firsts == summary["env_steps"] == 1000
    assert rt.shared.events[:4] == ["vent", "flush", "writer_closed", "checkpoint"]
    ck = json.loads(sorted((tmp_path / "checkpoints").glob("ckpt-*.json"))[-1].read_text())
    assert ck["env_steps"] == 1000 and ck["updates"] == summary["updates"]
    recs = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert any(r.get("train/update_ms", 0) > 0 for r in recs)          # the learner's own update time, reported
    assert summary["learner_update_ms"] > 0


def test_kill_9_of_the_learner_vents_says_so_and_keeps_every_collected_step(tmp_path):
    lines = []
    rt = Runtime(cfg_for(**{"train.steps": 10**6}), tmp_path, speed=50.0, minutes=1.0, eval_limit_steps=10,
                 log=lines.append)

    def kill_when_learning():
        end = time.monotonic() + 60
        while time.monotonic() < end:
            learner = getattr(rt, "learner", None)
            if learner is not None and learner.pid and rt.shared.updates >= 3:
                os.kill(learner.pid, signal.SIGKILL)
                return
            time.sleep(0.01)
    killer = threading.Thread(target=kill_when_learning, daemon=True)
    killer.start()
    t0 = time.monotonic()
    with pytest.raises(ThreadFailed, match="learner process ended \\(killed by signal 9\\)"):
        rt.run()
    killer.join()
    assert time.monotonic() - t0 < 50                                  # stopped at once, not at --minutes
    assert any("venting" in m or "vents" in m for m in lines if "learner process ended" in m), lines
    ev = rt.shared.events
    assert ev.index("vent") < ev.index("flush") < ev.index("writer_closed") and "checkpoint" not in ev
    assert rt.device.vents >= 1
    rows, firsts = disk_rows(tmp_path)
    assert rows - firsts == rt.shared.env_steps > 200                  # every collected step reached the disk


def test_kill_9_of_the_collector_ends_the_learner_without_a_new_checkpoint(tmp_path):
    run = tmp_path / "run"
    args = ["train", "--preset", PRESET, "--realtime", "--speed", "25", "--steps", "100000", "--run-dir", str(run),
            "--set", "train.checkpoint_every=150", "--set", "train.snapshot_every_s=0.2", "--set", "train.eval_every=0"]
    proc = subprocess.Popen([sys.executable, "-c", CHILD, *args], env=dict(os.environ, OPENBLAS_NUM_THREADS="1"),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    reader = threading.Thread(target=lambda: err.extend(proc.stderr), daemon=True)
    reader.start()
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and len(list((run / "checkpoints").glob("ckpt-*.json"))) < 2:
            assert proc.poll() is None, "".join(err)[-2000:]
            time.sleep(0.05)
        pid = int(re.search(r"learner process: pid (\d+)", "".join(err)).group(1))
        assert not gone(pid)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    ckpts = sorted(p.name for p in (run / "checkpoints").glob("ckpt-*.npz"))
    end = time.monotonic() + 20
    while time.monotonic() < end and not gone(pid):
        time.sleep(0.05)
    assert gone(pid), "the learner outlived its collector"
    after = sorted(p.name for p in (run / "checkpoints").glob("ckpt-*.npz"))
    # the learner writes nothing after it sees the kill; a checkpoint it was writing at that moment may complete
    assert len(set(after) - set(ckpts)) <= 1, (ckpts, after)


def _chunk(n: int, first: bool = True) -> dict:
    data = {k: np.zeros((n, 4), np.float32) for k in ("obs", "target", "tau", "tau_prev")}
    data.update(action=np.zeros((n, 2), np.float32), reward=np.zeros(n, np.float32),
                is_first=np.zeros(n, bool), is_last=np.zeros(n, bool))
    data["is_first"][0] = first
    return {k: data[k] for k in KEYS}


def test_disk_replay_takes_in_the_chunks_another_process_writes_and_skips_a_damaged_one(tmp_path):
    writer = Replay(tmp_path / "episodes")                # the collector's side
    writer.add(_chunk(30))
    reader = DiskReplay(tmp_path / "episodes")            # the learner's side
    assert reader.steps == 30 and reader.refresh() == 0
    writer.add(_chunk(20))
    (tmp_path / "episodes" / "broken-10.npz").write_bytes(b"PK\x03\x04 not a zip")
    assert reader.refresh() == 20 and reader.steps == 50
    assert len(reader.skipped) == 1 and reader.skipped[0].startswith("broken-10.npz")
    assert reader.refresh() == 0 and len(reader.skipped) == 1           # each file is read once
    assert reader.sample(2, 20)["obs"].shape == (2, 20, 4)


def test_the_watcher_hands_over_each_new_snapshot_and_ignores_an_old_runs(tmp_path):
    cfg = make_config(PRESET)
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0)
    path = tmp_path / "snapshot.npz"
    save_snapshot(agent, path, 3, 100)                    # left by an earlier run in this directory
    handoff, logs = Handoff(), []
    w = SnapshotWatcher(cfg, path, handoff, 1, 2, threading.Event(), logs.append)
    assert not w.check() and handoff.latest is None       # a fresh run does not act with it
    save_snapshot(agent, path, 7, 200)
    assert w.check() and handoff.latest[0] == 7 and handoff.published == 1
    assert not w.check()                                  # unchanged file: nothing to do
    path.write_bytes(b"damaged")
    assert not w.check() and handoff.latest[0] == 7 and "not loaded" in logs[-1]
    resumed = SnapshotWatcher(cfg, tmp_path / "none.npz", Handoff(), 1, 2, threading.Event(), logs.append,
                              take_existing=True)
    assert not resumed.check()                            # no file yet


def test_a_residual_controller_run_trains_and_acts_on_its_pid_across_the_process_boundary(tmp_path):
    cfg = cfg_for(**{"ac.controller": "tracker+pid", "train.steps": 700})
    rt = Runtime(cfg, tmp_path, speed=50.0, eval_limit_steps=10, log=lambda m: None)
    summary = rt.run()
    assert summary["updates"] > 0 and rt.shared.swaps >= 1
    assert rt.collector.policy.pid is not None                          # the snapshot carried the PID's gains
    assert rt.collector.policy.pid.gains == rt.agent.pid.gains


def test_a_learner_that_cannot_write_its_final_checkpoint_fails_the_run_and_says_so(tmp_path, monkeypatch):
    import tracker_lite.run.learner_proc as lp
    rt = Runtime(cfg_for(**{"train.steps": 400}), tmp_path, speed=50.0, eval_limit_steps=10, log=lambda m: None)
    real_finish = lp.LearnerProcess.finish

    def finish_after_kill(self, env_steps, episodes, timeout_s=60.0):
        os.kill(self.pid, signal.SIGKILL)                 # the learner ends between the stop and its checkpoint
        self.process.join(10)
        return real_finish(self, env_steps, episodes, timeout_s)
    monkeypatch.setattr(lp.LearnerProcess, "finish", finish_after_kill)
    with pytest.raises(ThreadFailed, match="ended without its final checkpoint"):
        rt.run()
    rows, firsts = disk_rows(tmp_path)
    assert rows - firsts == rt.shared.env_steps == 400
