"""Collect whole episodes with a fixed behaviour through the episode driver (no learning): for checks."""
from __future__ import annotations

import numpy as np

from ..config import Config
from ..hw import factory
from ..envs.tracking import TrackingEnv
from .driver import draw_episode, prefill_behaviour, run_episode, training_trajectories
from .replay import KEYS


class _Rows(list):
    def add(self, row: dict) -> None:
        self.append(row)


def collect_episodes(cfg: Config, n_steps: int, seed: int, behaviour_for=None) -> list[dict]:
    """Episodes of `cfg.env.episode_steps` on random training targets, exploratory behaviour by default.

    Returns a list of replay-format dicts of arrays (see tracker_lite.run.replay), (T, ...) each.
    """
    rng = np.random.default_rng([seed, 5])
    trajs = training_trajectories(cfg, seed + 1000)
    env = factory.make_env_for(cfg, seed=seed)
    tracking = TrackingEnv(env, cfg.task)
    behaviour_for = behaviour_for or (lambda ep: prefill_behaviour(cfg, env, ep, rng))
    episodes, total, ep = [], 0, 0
    while total < n_steps:
        traj, sim_seed = draw_episode(trajs, rng)
        rows = _Rows()
        run_episode(tracking, behaviour_for(ep), traj, sim_seed, replay=rows, p_limit_kpa=cfg.env.p_limit_kpa)
        episodes.append({k: np.stack([row[k] for row in rows]) for k in KEYS})
        total += len(rows) - 1
        ep += 1
    return episodes
