"""Run one controller over one trajectory and keep everything that happened, step by step.

Row t of an `EpisodeLog` is control step t (see tracker_lite/envs/tracking.py for the index
convention): the observation obs_t, the target of step t, the command a_t sent at step t
(NaN in the last row: nothing is sent after the last observation) and the reward r_t that
arrived with obs_t (NaN in row 0: reset gives no reward).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..task.reward import mse as task_mse
from ..task.trajectory import Trajectory


@dataclass
class EpisodeLog:
    """Arrays of one episode; T rows (fewer if the env cut the episode short)."""

    name: str
    t_s: np.ndarray              # (T,)
    target_deg: np.ndarray       # (T, n)
    angle_deg: np.ndarray        # (T, n) measured
    velocity_dps: np.ndarray     # (T, n) measured
    true_angle_deg: np.ndarray   # (T, n) simulator truth (NaN on a rig)
    pressure_kpa: np.ndarray     # (T, m) measured
    command_kpa: np.ndarray      # (T, m) a_t; last row NaN
    reward: np.ndarray           # (T,) r_t; row 0 NaN

    @property
    def n_steps(self) -> int:
        return len(self.t_s)

    @property
    def mse(self) -> float:
        """Paper's MSE (deg^2): measured angle vs target over steps 1..T-1 (the ones an action reached)."""
        return task_mse(self.angle_deg[1:], self.target_deg[1:])

    @property
    def rmse(self) -> float:
        return float(np.sqrt(self.mse))

    @property
    def max_error(self) -> float:
        return float(np.max(np.abs(self.angle_deg[1:] - self.target_deg[1:])))

    @property
    def total_reward(self) -> float:
        return float(np.nansum(self.reward))


def run_episode(tracking_env, controller, traj: Trajectory, seed: int | None = None) -> EpisodeLog:
    """Reset `tracking_env` on `traj`, drive it with `controller` until the end, return the log."""
    n, m = int(tracking_env.n_joints), int(tracking_env.n_muscles)
    T = traj.n_steps
    log = {k: np.full((T, w), np.nan) for k, w in (("angle", n), ("vel", n), ("true", n), ("target", n),
                                                    ("p", m), ("u", m))}
    rew = np.full(T, np.nan)
    controller.reset()
    obs, info = tracking_env.reset(seed=seed, options={"trajectory": traj})
    t = 0

    def record(t: int, obs, info) -> None:
        obs = np.asarray(obs, np.float64)
        log["angle"][t], log["vel"][t], log["p"][t] = obs[:n], obs[n:2 * n], obs[2 * n:2 * n + m]
        log["true"][t] = np.asarray(info.get("true_angle_deg", np.full(n, np.nan)), np.float64)
        log["target"][t] = info["target_deg"]

    record(0, obs, info)
    truncated = False
    while not truncated:
        action = np.asarray(controller.act(obs, info["tau"]), np.float64)      # a_t from (obs_t, tau_t)
        log["u"][t] = action
        obs, r, _, truncated, info = tracking_env.step(action)                 # obs_{t+1}, r_{t+1}
        t += 1
        record(t, obs, info)
        rew[t] = r
    k = t + 1
    return EpisodeLog(traj.name, traj.t_s[:k].copy(), log["target"][:k], log["angle"][:k], log["vel"][:k],
                      log["true"][:k], log["p"][:k], log["u"][:k], rew[:k])
