"""Synchronous training: the episode driver with the learner called inline after every env step.

Simulator runs only (fast, and bit-for-bit reproducible from a seed) and tests: the inline updates would
keep a rig waiting for its next command past the device's watchdog, so a rig trains through runtime.py's
collector and learner threads. The run's
parts, resume, progress line and summary are session.py's; the learner's schedule is
learner.py's; stepping is driver.py's. Everything a run writes lives in its run directory:
config.json, metrics.jsonl, episodes/*.npz, checkpoints/, snapshot.npz, eval-*/.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

from ..config import Config
from ..hw import factory
from ..envs.tracking import TrackingEnv
from .driver import draw_episode, prefill_behaviour, run_episode
from .learner import LearnerCore
from .policy import SNAPSHOT, PolicyController, save_snapshot
from .replay import ChunkWriter
from .schedules import Every
from .session import default_log, episode_rng, finish, open_run, progress_line


def train(cfg: Config, run_dir: Path, resume: bool = False,
          minutes: float | None = None, log: Callable[[str], None] = default_log,
          eval_limit_steps: int | None = None) -> dict:
    """Train Tracker synchronously on the simulator; returns the summary dict."""
    tc = cfg.train
    env = factory.make_env_for(cfg, port=None, seed=tc.seed)
    try:
        run = open_run(cfg, run_dir, int(env.n_joints), int(env.n_muscles), resume, log, eval_limit_steps)
        progress, agent = run.progress, run.agent
        tracking = TrackingEnv(env, cfg.task)
        rng = episode_rng(tc.seed, progress.env_steps)
        core = LearnerCore(run)
        writer = ChunkWriter(run.replay, tc.chunk_len)
        prints = Every(max(50, tc.steps // 100), progress.env_steps)
        t_start, steps_start = time.monotonic(), progress.env_steps
        deadline = None if minutes is None else t_start + 60 * minutes

        def after_step() -> bool:
            progress.env_steps += 1
            steps = progress.env_steps
            for _ in range(core.due(steps)):
                core.update(steps)
            core.periodic(steps, progress.episodes)
            if prints(steps):
                elapsed = time.monotonic() - t_start
                sps = (steps - steps_start) / max(elapsed, 1e-9)
                eta = (tc.steps - steps) / max(sps, 1e-9)
                if deadline is not None:
                    eta = min(eta, deadline - time.monotonic())
                run.metrics({"step": steps, "wall_time": time.time(), "updates": agent.updates, "fps": sps,
                             **{k: float(v) for k, v in run.last_metrics.items()}})
                log(progress_line(run, steps, agent.updates, sps, eta))
            return steps < tc.steps and (deadline is None or time.monotonic() < deadline)

        try:
            while progress.env_steps < tc.steps and (deadline is None or time.monotonic() < deadline):
                traj, seed = draw_episode(run.trajs, rng)
                if progress.env_steps < tc.prefill_steps:
                    behaviour = prefill_behaviour(cfg, env, progress.episodes, rng)
                else:
                    behaviour = PolicyController(agent, cfg.env.p_limit_kpa, explore=True)
                run_episode(tracking, behaviour, traj, seed, replay=writer, p_limit_kpa=cfg.env.p_limit_kpa,
                            after_step=after_step)
                progress.episodes += 1
        except KeyboardInterrupt:
            log("interrupted: saving what was collected and a checkpoint")
            raise
        finally:
            writer.flush()
            run.ckpts.save(agent, progress)
            if agent.updates > 0:
                save_snapshot(agent, run.run_dir / SNAPSHOT, agent.updates, progress.env_steps)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    return finish(run, t_start)
