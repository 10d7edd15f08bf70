"""Threaded runtime: collector and learner together on the simulator (smallest preset, sped up)."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tracker_lite.config import PRESETS, make_config
from tracker_lite.files import load_npz
from tracker_lite.run.collector import Handoff, PacedEnv, timing_summary
from tracker_lite.run.policy import load_snapshot
from tracker_lite.run.runtime import Runtime

SPEED = 50.0          # 2 ms control periods: a run of a few hundred steps takes about a second
PRESET = "tiny" if "tiny" in PRESETS else "debug"      # the smallest preset: mechanics, not learning


def debug_cfg(**over):
    base = {"train.steps": 500, "train.snapshot_every_s": 0.1, "train.eval_every": 0, "train.prefill_steps": 200,
            "train.train_ratio": 0.1, "env.episode_steps": 100, "train.pretrain_updates": 5,
            "train.checkpoint_every": 200, "train.report_every_s": 0.2}
    base.update(over)
    return make_config(PRESET, {k: str(v) for k, v in base.items()})


def disk_rows(run_dir):
    """(rows, first rows) over every chunk file of the run."""
    chunks = [load_npz(p) for p in sorted((run_dir / "episodes").glob("*.npz"))]
    return sum(len(c["obs"]) for c in chunks), sum(int(c["is_first"].sum()) for c in chunks)


def metrics(run_dir):
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def test_collector_and_learner_run_together_and_stop_cleanly(tmp_path):
    # 800 steps after the prefill, and the collector holds for a ratio floor between episodes: the learner (its
    # own process, whose start-up can outlast 1.6 s of paced control on a loaded machine) has to publish while
    # the collector runs, not only at the end
    cfg = debug_cfg(**{"train.steps": 1000, "train.ratio_floor": 0.05})
    rt = Runtime(cfg, tmp_path, speed=SPEED, eval_limit_steps=10, log=lambda m: None)
    summary = rt.run()

    assert summary["env_steps"] == cfg.train.steps and summary["updates"] > 0
    # the snapshot version advanced and the collector swapped several in while it ran
    assert rt.handoff.published >= 3 and rt.shared.swaps >= 2, (rt.handoff.published, rt.shared.swaps)
    recs = [r for r in metrics(tmp_path) if "policy/version" in r]
    versions = [r["policy/version"] for r in recs]
    assert versions == sorted(versions) and versions[-1] > 0, versions
    assert all(r["policy/age_s"] is not None and r["policy/age_s"] >= 0 for r in recs if r["policy/version"] >= 0)
    assert rt.collector.policy is not rt.agent       # the collector acts with its own copy, never the learner's
    _, _, meta = load_snapshot(tmp_path / "snapshot.npz")
    assert meta["version"] == summary["updates"]
    # the replay grew by every step collected: nothing buffered was lost on the clean stop
    rows, firsts = disk_rows(tmp_path)
    assert rows - firsts == summary["env_steps"]
    assert rt.replay.steps == rows and summary["chunks_written"] == len(list((tmp_path / "episodes").glob("*.npz")))
    # clean stop: threads gone; the collector vented before flushing, and the env was vented again on close
    assert not rt.collector.is_alive() and not rt.learner.is_alive()
    assert rt.shared.events[:4] == ["vent", "flush", "writer_closed", "checkpoint"], rt.shared.events
    assert rt.device.vents >= 2
    assert list((tmp_path / "checkpoints").glob("ckpt-*.npz"))
    assert summary["timing"]["n"] == summary["env_steps"]
    assert not list(tmp_path.rglob("*.tmp"))


def test_stop_mid_episode_vents_and_keeps_the_partial_chunk(tmp_path):
    cfg = debug_cfg(**{"train.steps": 10**6})
    rt = Runtime(cfg, tmp_path, speed=SPEED, minutes=0.02, eval_limit_steps=10, log=lambda m: None)
    summary = rt.run()
    assert 50 < summary["env_steps"] < cfg.train.steps
    assert rt.shared.events.index("vent") < rt.shared.events.index("flush")
    rows, firsts = disk_rows(tmp_path)
    assert rows - firsts == summary["env_steps"], "steps collected before the stop are missing from the replay"


def test_train_ratio_cap_holds(tmp_path):
    cap = 0.02
    floor = 0.75 * cap        # the floor holds each episode until the learner has caught up, so the run cannot
    cfg = debug_cfg(**{"train.train_ratio": cap, "train.ratio_floor": floor, "train.steps": 700})   # starve it
    rt = Runtime(cfg, tmp_path, speed=SPEED, eval_limit_steps=10, log=lambda m: None)
    summary = rt.run()
    pre = cfg.train.prefill_steps
    checked = 0
    for r in metrics(tmp_path):
        if "updates" in r and "train/ratio" in r:
            assert r["updates"] <= cap * max(0, r["step"] - pre) + 1, r
            checked += 1
    assert checked >= 3
    assert summary["updates"] <= cap * (summary["env_steps"] - pre) + 1
    ep = cfg.env.episode_steps                  # between the floor and the cap: the cap is what limits it
    assert summary["updates"] >= floor * (summary["env_steps"] - ep - pre), "the learner stayed below the floor"


def test_ratio_floor_holds_the_next_episode_until_the_learner_catches_up(tmp_path):
    # one update per 1 ms control period is out of any learner's reach (the smallest preset's update takes
    # several ms), so the floor must hold the collector: the hold itself is exercised, not only its bound
    floor = 1.0
    cfg = debug_cfg(**{"train.train_ratio": 1.0, "train.ratio_floor": floor, "train.steps": 400})
    rt = Runtime(cfg, tmp_path, speed=100.0, eval_limit_steps=10, log=lambda m: None)
    summary = rt.run()
    pre, ep = cfg.train.prefill_steps, cfg.env.episode_steps
    # the floor is checked at each episode start, so at most one episode's steps run below it
    assert summary["updates"] >= floor * (summary["env_steps"] - ep - pre), summary["updates"]
    assert rt.shared.floor_waits_s > 0


class SlowFake:
    """Instant env with the FingerEnv attributes; counts the commands it receives."""

    n_joints, n_muscles, period_s, p_limit_kpa = 1, 2, 0.1, 300.0

    def __init__(self):
        self.commands = []

    def reset(self, seed=None, options=None):
        return np.zeros(4), {}

    def step(self, action):
        self.commands.append(np.asarray(action, float).copy())
        return np.zeros(4), 0.0, False, False, {}


def test_paced_env_measures_latency_and_holds_the_command_through_missed_periods():
    inner = SlowFake()
    env = PacedEnv(inner, speed=10.0)                   # 10 ms periods
    env.reset()
    t0 = time.perf_counter()
    env.step([1.0, 2.0])
    assert time.perf_counter() - t0 >= 0.009           # the next observation arrives one period later
    time.sleep(0.025)                                   # the host misses two periods (more on a loaded machine)
    env.step([3.0, 4.0])
    k = env.missed
    assert 2 <= k <= 10
    assert [list(c) for c in inner.commands] == [[1, 2]] * (1 + k) + [[3, 4]]   # the device held [1, 2] meanwhile
    t = env.timing()
    assert t["n"] == 2 and t["max_ms"] >= 25.0 and t["missed"] == k
    env.vent()
    assert env.vents == 1


def test_timing_summary_counts_periods_missed():
    t = timing_summary([0.001, 0.002, 0.25], period_s=0.1)
    assert t["n"] == 3 and t["missed"] == 2 and t["max_ms"] == pytest.approx(250.0)


def test_handoff_is_a_reference_swap():
    h = Handoff()
    assert h.latest is None
    obj = object()
    h.publish(7, obj)
    version, agent, _ = h.latest
    assert version == 7 and agent is obj and h.published == 1


def test_a_resume_below_the_floor_collects_and_never_waits_for_itself(tmp_path):
    """A base run that ended below the fine-tune's floor: the floor counts from the resume, so nothing deadlocks."""
    base = debug_cfg(**{"train.train_ratio": 0.05, "train.steps": 600})
    summary = Runtime(base, tmp_path, speed=SPEED, eval_limit_steps=10, log=lambda m: None).run()
    done, updates = summary["env_steps"], summary["updates"]
    floor = 0.4
    assert updates < floor * (done - base.train.prefill_steps), "the base run must end below the resume's floor"
    resumed = debug_cfg(**{"train.train_ratio": 0.5, "train.ratio_floor": floor, "train.steps": done + 300})
    said = []
    rt = Runtime(resumed, tmp_path, resume=True, speed=SPEED, minutes=1.0, eval_limit_steps=10, log=said.append)
    summary = rt.run()
    assert summary["env_steps"] == done + 300, "the resumed run stalled below its floor"
    new_updates = summary["updates"] - updates
    ep = resumed.env.episode_steps          # the floor is checked at episode starts: one episode may run below it
    assert new_updates >= int(floor * (300 - ep)), (new_updates, summary)
    assert not any("holding (vented)" in m and f"at {done} env steps" in m for m in said), said


def test_a_floor_hold_longer_than_five_periods_says_what_it_waits_for():
    import threading
    from types import SimpleNamespace
    from tracker_lite.run.collector import Collector, Shared
    cfg = debug_cfg(**{"train.train_ratio": 0.5, "train.ratio_floor": 0.4, "env.control_period_s": 0.02})
    sh = Shared(env_steps=1200, updates=100, ratio_start_steps=1000, ratio_start_updates=100)   # due: 80 more
    said, vents = [], []
    fake = SimpleNamespace(cfg=cfg, shared=sh, safety=SimpleNamespace(vent=lambda: vents.append(1)), log=said.append)
    t = threading.Thread(target=Collector._hold_for_floor, args=(fake,))
    t.start()
    time.sleep(0.5)                            # 25 periods of 20 ms
    assert t.is_alive() and vents == [1]
    assert said == ["collector: holding (vented) for the learner: 100 updates, train.ratio_floor 0.4 needs 180 at "
                    "1200 env steps"], said
    sh.updates = 180                           # the learner catches up: the hold ends and says so
    t.join(2.0)
    assert not t.is_alive() and said[-1].startswith("collector: the learner reached 180 updates after ")
    sh2 = Shared(env_steps=1200, updates=100, ratio_start_steps=1200, ratio_start_updates=100)   # a fresh resume
    Collector._hold_for_floor(SimpleNamespace(cfg=cfg, shared=sh2, safety=fake.safety, log=said.append))
    assert vents == [1], "a resume is not held for the steps of its base run"


def test_progress_line_eta_is_dashes_when_nothing_moves(tmp_path):
    from tracker_lite.run.session import open_run, progress_line
    run = open_run(debug_cfg(), tmp_path, 1, 2, log=lambda m: None)
    assert progress_line(run, 1300, 4392, 0.0, 1e13).endswith("ETA --")
    assert progress_line(run, 1300, 0, 5.0, 120.0).endswith("ETA 2.0 min")
    assert "prefill (no updates yet)" in progress_line(run, 100, 0, 5.0, 120.0)
    assert "prefill (no updates yet)" not in progress_line(run, 1300, 4392, 0.0, 1e13)
