"""The learner: when updates are due, one pretrain, the updates themselves, periodic eval and checkpoints.

`LearnerCore` is the one copy of that logic. The synchronous trainer calls it inline after every
env step; the learner process of the real-time runtime (learner_proc.py) calls it in its own loop:

    wait while no update is due (prefill not done, the replay holds no window, or updates / env
      step has reached train.train_ratio: the `Ratio` schedule, counted from the end of prefill)
    once, before the first update of a fresh agent: train.pretrain_updates world-model-only updates
    one Agent.train update on a (B, T) batch
    every train.snapshot_every_s (learner process only): snapshot.npz (atomic), which the collector loads
    every train.eval_every env steps: the suite evaluation on the simulator, logged to metrics.jsonl
    every train.checkpoint_every env steps: a checkpoint and the snapshot file

The learner never touches the env; it shares only the replay, the snapshot file and counters. On a rig the
periodic evaluation (train.rig_eval_every) is `RigEvaluations`, which the collector runs between
training episodes on the rig it collects with.
"""
from __future__ import annotations

import threading
from typing import Callable

from ..task.suites import suite_for
from .evaluate import evaluate_suite
from .guard import UpdateGuard
from .policy import SNAPSHOT, PolicyController, save_snapshot
from .schedules import Every, Ratio, lr_scale
from .session import TrainingRun, evaluate_now, record_eval


class LearnerCore:
    """Trains `run.agent` from `run.replay` at most `train.train_ratio` updates per env step after prefill."""

    def __init__(self, run: TrainingRun) -> None:
        self.run, tc = run, run.cfg.train
        self.ratio = Ratio(tc.train_ratio, tc.prefill_steps, run.ratio_start_steps, run.agent.updates)
        self.evals = Every(tc.eval_every, run.progress.env_steps)
        if run.port is not None:                # train.eval_every is the simulator's; on a rig, rig_eval_every
            run.log(f"periodic evaluation on the rig at {run.port} every {tc.rig_eval_every} env steps, between "
                    "training episodes; the final one runs there too" if tc.rig_eval_every > 0 else
                    f"no periodic evaluation on the rig at {run.port} (train.rig_eval_every is 0, the default for a "
                    "rig); the final one runs there")
        self.saves = Every(tc.checkpoint_every, run.progress.env_steps)
        self.guard = UpdateGuard(run.log)          # bad updates roll back to the last verified state
        self.guard.keep(run.agent)

    def due(self, steps: int) -> int:
        """Updates to run now after `steps` env steps (0 while the replay holds no full window)."""
        tc = self.run.cfg.train
        n = 0 if self.guard.paused else self.ratio.due(steps, self.run.agent.updates)
        return n if n and self.run.replay.num_windows(tc.seq_len) else 0

    def update(self, steps: int, stop: threading.Event | None = None) -> dict:
        """One update (preceded, for a fresh agent, by the pretrain); returns its metrics."""
        run, tc = self.run, self.run.cfg.train
        agent = run.agent
        if agent.updates == 0 and tc.pretrain_updates > 0:
            run.log(f"prefill done ({run.replay.steps} steps): {tc.pretrain_updates} world-model updates first")
            for _ in range(tc.pretrain_updates):
                if stop is not None and stop.is_set():
                    return run.last_metrics
                run.last_metrics = self.guard.update(
                    agent, lambda: agent.train_world_model(run.replay.sample(tc.batch, tc.seq_len))[0])
        agent.lr_scale = lr_scale(tc, steps)
        run.last_metrics = self.guard.update(agent, lambda: agent.train(run.replay.sample(tc.batch, tc.seq_len)))
        return run.last_metrics

    def periodic(self, steps: int, episodes: int) -> None:
        """The evaluation (once the agent has learnt) and the checkpoint, when their schedules say so."""
        run = self.run
        if (self.evals(steps) and run.agent.updates > 0 and steps < run.cfg.train.steps   # the last: finish()'s
                and run.port is None):          # on a rig the collector runs them (RigEvaluations)
            evaluate_now(run, steps)
        if self.saves(steps):                  # also before the first update: a resume keeps the counters
            self.checkpoint(steps, episodes)

    def checkpoint(self, steps: int, episodes: int) -> None:
        """Checkpoint (agent, optimisers, counters) and, once the agent has learnt, the snapshot file."""
        run = self.run
        run.progress.env_steps, run.progress.episodes = steps, episodes
        run.ckpts.save(run.agent, run.progress)      # read back and verified before it replaces anything
        self.guard.keep(run.agent)
        if run.agent.updates > 0:
            save_snapshot(run.agent, run.run_dir / SNAPSHOT, run.agent.updates, steps)


class RigEvaluations:
    """The periodic evaluation on a rig, every train.rig_eval_every env steps (0: none), between training episodes,
    since the rig is the collector's: the threaded runtime's collector calls it (train --port always runs that; the
    synchronous trainer's inline updates would starve a rig's watchdog). It runs the preset's suite on the rig the
    run collects with, the newest snapshot's mean action, with `eval --port`'s settle and re-arm (each trajectory's
    reset vents, waits for the finger to settle and arms); its steps are not training steps (no replay rows).
    `steps()` is the run's env step count, `stopping()` true once the run is ending."""

    def __init__(self, run: TrainingRun, env, steps: Callable[[], int], stopping: Callable[[], bool]) -> None:
        self.run, self.env, self.steps, self.stopping = run, env, steps, stopping
        self.due = Every(run.cfg.train.rig_eval_every, run.progress.env_steps)

    def __call__(self, policy, version: int) -> str | None:
        """Evaluate `policy` (an ActingPolicy or the Agent; None before the first snapshot) if one is due; the safe
        state that cut the evaluation short, if one did (collection then stops as after any safe state)."""
        run = self.run
        steps = self.steps()
        if not self.due(steps) or policy is None or steps >= run.cfg.train.steps:   # the last: finish()'s
            return None
        cfg = run.cfg
        make = lambda c, run_dir=None, env=None: PolicyController(policy, cfg.env.p_limit_kpa)   # noqa: E731
        make.label = "tracker"
        run.log(f"evaluating snapshot v{version} on the rig at {run.port} ({suite_for(cfg)} suite; training waits)")
        res = evaluate_suite(cfg, make, suite_for(cfg), seed=cfg.train.seed, port=run.port, env=self.env,
                             limit_steps=run.eval_limit_steps, after_step=lambda: not self.stopping())
        if res.get("stopped_by") == "stop":                   # the run is ending: the final evaluation follows
            run.log(f"the evaluation on the rig at {run.port} was cut short by the run's end")
            return None
        record_eval(run, steps, res, {"policy/version": version}, policy=f"snapshot v{version} (after {version} updates)")
        return res.get("stopped_by")
