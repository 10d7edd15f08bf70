"""The learner thread: samples the replay, trains, publishes policy snapshots, checkpoints.

Loop (until the stop event):
    wait while prefill is not done, the replay holds no window, or updates / env step has reached
      the cap train.train_ratio (the `Ratio` schedule, counted from the end of prefill)
    once, when prefill ends: train.pretrain_updates world-model-only updates (as the sync loop)
    one Agent.train update on a (B, T) batch
    every train.snapshot_every_s: snapshot.npz (atomic) + a ready acting Agent handed to the collector
    every train.checkpoint_every env steps: a checkpoint (and the snapshot file);
    every train.eval_every env steps: the suite evaluation, logged to metrics.jsonl

The learner never touches the env; it shares only the replay, the Handoff and counters.
"""
from __future__ import annotations

import copy
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config
from ..model.agent import Agent
from .collector import Handoff, Shared
from .policy import SNAPSHOT, save_snapshot
from .replay import Replay
from .schedules import Clock, Every, Ratio, lr_scale
from .train_loop import Checkpoints, Progress, evaluate_policy


class Learner(threading.Thread):
    """Trains `agent` from `replay` at most `train.train_ratio` updates per env step after prefill."""

    def __init__(self, cfg: Config, agent: Agent, acting_template: Agent, replay: Replay, shared: Shared,
                 handoff: Handoff, ckpts: Checkpoints, progress: Progress, run_dir: Path,
                 write_metrics: Callable[[dict], None], log: Callable[[str], None],
                 eval_limit_steps: int | None = None, ratio_start_steps: int | None = None) -> None:
        super().__init__(name="learner", daemon=True)
        self.cfg, self.agent, self.template, self.replay = cfg, agent, acting_template, replay
        self.shared, self.handoff, self.ckpts, self.progress = shared, handoff, ckpts, progress
        self.run_dir, self.write_metrics, self.log = Path(run_dir), write_metrics, log
        self.eval_limit_steps = eval_limit_steps
        tc = cfg.train
        start = progress.env_steps if ratio_start_steps is None else ratio_start_steps   # a resume: its checkpoint
        self.ratio = Ratio(tc.train_ratio, tc.prefill_steps, start, agent.updates)
        self.last_metrics: dict = {}
        self.idle_s = 0.0                      # time spent waiting once there was data (cap reached)
        self.t_data = float("nan")             # monotonic time training could start (prefill done)
        self.t_started = time.monotonic()

    # ------------------------------------------------------------------ loop
    def run(self) -> None:
        sh, tc = self.shared, self.cfg.train
        publish = Clock(tc.snapshot_every_s)
        saves, evals = Every(tc.checkpoint_every, sh.env_steps), Every(tc.eval_every, sh.env_steps)
        has_data = False
        self.t_started = time.monotonic()
        try:
            if self.agent.updates > 0:          # resumed: the collector acts with the restored policy at once
                self.publish()
            while not sh.stop.is_set():
                steps = sh.env_steps
                if not has_data:
                    has_data = steps >= tc.prefill_steps and self.replay.num_windows(tc.seq_len) > 0
                    if has_data:
                        self.t_data = time.monotonic()
                        self.pretrain()
                if not has_data or self.ratio.over_cap(steps, self.agent.updates):
                    t0 = time.perf_counter()
                    sh.stop.wait(0.005)
                    self.idle_s += (time.perf_counter() - t0) if has_data else 0.0
                    continue
                self.agent.lr_scale = lr_scale(tc, steps)
                self.last_metrics = self.agent.train(self.replay.sample(tc.batch, tc.seq_len))
                sh.updates = self.agent.updates
                if self.agent.updates == 1 or publish():
                    self.publish()
                if saves(steps):
                    self.checkpoint()
                if evals(steps):
                    self.evaluate()
        except BaseException as e:  # noqa: BLE001 - reported by the runtime, which stops everything
            sh.errors.append(("learner", e))
            sh.stop.set()

    def pretrain(self) -> None:
        """World-model-only updates once prefill ends (train.pretrain_updates; fresh agents only), as the sync loop."""
        n, tc = self.cfg.train.pretrain_updates, self.cfg.train
        if n <= 0 or self.agent.updates > 0:
            return
        self.log(f"prefill done ({self.replay.steps} steps): {n} world-model updates first")
        for _ in range(n):
            if self.shared.stop.is_set():
                return
            self.last_metrics, _ = self.agent.train_world_model(self.replay.sample(tc.batch, tc.seq_len))

    # ------------------------------------------------------------------ outputs
    def publish(self) -> int:
        """Snapshot file (atomic) and an acting Agent with these parameters for the collector."""
        version = self.agent.updates
        save_snapshot(self.agent, self.run_dir / SNAPSHOT, version, self.shared.env_steps)
        acting = copy.copy(self.template)       # shallow: load() below replaces wm and actor wholesale
        acting.rng = np.random.default_rng([self.cfg.train.seed, 9, version])
        acting.load(self.agent.snapshot())
        self.handoff.publish(version, acting)
        return version

    def progress_now(self) -> Progress:
        p = self.progress
        p.env_steps, p.episodes = self.shared.env_steps, self.shared.episodes
        return p

    def checkpoint(self) -> None:
        """Checkpoint (agent, optimisers, counters) and the snapshot file."""
        if self.agent.updates == 0:
            return
        self.ckpts.save(self.agent, self.progress_now())
        save_snapshot(self.agent, self.run_dir / SNAPSHOT, self.agent.updates, self.shared.env_steps)

    def evaluate(self) -> None:
        res = evaluate_policy(self.cfg, self.agent, None, self.cfg.train.seed, self.eval_limit_steps)
        self.progress.last_eval_mse = res["mean"]
        self.write_metrics({"step": self.shared.env_steps, "wall_time": time.time(), "updates": self.agent.updates,
                            "eval/mse_mean": res["mean"], "eval/mse_std": res["std"]})
        self.log(f"eval at {self.shared.env_steps} env steps, {self.agent.updates} updates: "
                 f"MSE {res['mean']:.1f} +/- {res['std']:.1f} deg^2")

    def busy_fraction(self) -> float:
        """Share of the time since prefill ended spent training, publishing, checkpointing or evaluating."""
        since = time.monotonic() - self.t_data
        return float("nan") if not since > 0 else 1.0 - self.idle_s / since
