"""Collect whole episodes with a behaviour (no learning in the loop): for benchmarks and checks."""
from __future__ import annotations

import numpy as np

from ..config import Config
from ..envs import factory
from ..envs.tracking import TrackingEnv
from ..model.agent import kpa_to_action
from .replay import KEYS


def collect_episodes(cfg: Config, n_steps: int, seed: int, behaviour_for=None) -> list[dict]:
    """Episodes of `cfg.env.episode_steps` on random training targets, exploratory behaviour by default.

    Returns a list of replay-format dicts of arrays (see tracker_lite.run.replay).
    """
    from .train_loop import first_step, prefill_behaviour, step_row, training_trajectories
    rng = np.random.default_rng([seed, 5])
    trajs = training_trajectories(cfg, seed + 1000)
    env = factory.make_env_for(cfg, seed=seed)
    tracking = TrackingEnv(env, cfg.task)
    n, m = int(env.n_joints), int(env.n_muscles)
    behaviour_for = behaviour_for or (lambda ep: prefill_behaviour(cfg, env, ep, rng))
    episodes, total, ep = [], 0, 0
    while total < n_steps:
        traj = trajs[int(rng.integers(len(trajs)))]
        obs, info = tracking.reset(seed=int(rng.integers(2**31)), options={"trajectory": traj})
        rows = [first_step(obs, info, cfg, n, m)]
        beh = behaviour_for(ep)
        beh.reset()
        truncated = False
        while not truncated:
            tau_prev = info["tau"]
            a_kpa = beh.act(obs, info["tau"])
            obs, r, _, truncated, info = tracking.step(a_kpa)
            target = np.concatenate([info["target_deg"], info["target_dps"]])
            rows.append(step_row(obs, kpa_to_action(a_kpa, cfg.env.p_limit_kpa), r, target, info["tau"],
                                 tau_prev, False, truncated))
        episodes.append({k: np.stack([row[k] for row in rows]) for k in KEYS})
        total += len(rows) - 1
        ep += 1
    return episodes
