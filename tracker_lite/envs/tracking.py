"""TrackingEnv: adds a target trajectory, the tau window and the paper's reward to any env.

The wrapped env follows the FingerEnv contract: `reset(seed, options) -> (obs, info)`,
`step(action_kpa) -> (obs, 0.0, False, False, info)` with obs = [angle_deg (n),
velocity_dps (n), pressure_kpa (m)] and `info["true_angle_deg"]`; attributes `n_joints`,
`n_muscles`, `period_s`, `p_limit_kpa`, `angle_range_deg`.

Index convention (the one place it is defined; tests/run/test_driver.py checks it):
  * A trajectory of T rows gives an episode of T-1 steps, t = 0 .. T-2.
  * `reset` returns obs_0 and info with "tau" = tau_0 (targets of steps 1..l) and
    "target_deg" / "target_dps" of step 0.
  * At step t the agent sees obs_t and tau_t and sends a_t. `step(a_t)` returns obs_{t+1},
    r_{t+1} = reward(obs_{t+1}, target_{t+1}), terminated = False, truncated = (t+1 == T-1),
    and info with "tau" = tau_{t+1}, "target_deg" / "target_dps" of step t+1 and
    "true_angle_deg" (the simulator's noise-free angle at step t+1; NaN on a rig).
So the reward that follows an action is scored against the first target of the tau the action
was chosen with: r_{t+1} rates how well a_t reached tau_t's first entry.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..task.reward import reward as task_reward
from ..task.tau import tau_windows
from ..task.trajectory import Trajectory


class TrackingEnv:
    """Wrap `env` with a target trajectory; reset(options={"trajectory": traj}) picks the target."""

    def __init__(self, env, task_cfg, trajectories: Sequence[Trajectory] | None = None):
        self.env = env
        self.task_cfg = task_cfg
        self.trajectories = list(trajectories or [])
        self._rng = np.random.default_rng()
        self.trajectory: Trajectory | None = None
        self._tau: np.ndarray | None = None            # (T, 2*l*n) raw
        self.t = 0
        self._done = True

    def __getattr__(self, name: str) -> Any:           # n_joints, n_muscles, period_s, spaces ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def n_steps(self) -> int:
        """Steps in the current episode (T-1)."""
        return 0 if self.trajectory is None else self.trajectory.n_steps - 1

    def _pick(self, options: dict | None) -> Trajectory:
        traj = (options or {}).get("trajectory")
        if traj is None:
            if not self.trajectories:
                raise ValueError("TrackingEnv.reset needs options={'trajectory': traj} "
                                 "(or trajectories=[...] when building the TrackingEnv)")
            traj = self.trajectories[int(self._rng.integers(len(self.trajectories)))]
        n = int(self.env.n_joints)
        if traj.n_joints != n:
            raise ValueError(f"trajectory {traj.name!r} has {traj.n_joints} joint(s), the env has {n}")
        return traj

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode on a trajectory; returns (obs_0, info) with info["tau"] = tau_0."""
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self.trajectory = self._pick(options)
        self._tau = tau_windows(self.trajectory, self.task_cfg.lookahead)
        inner = {k: v for k, v in (options or {}).items() if k != "trajectory"} or None
        obs, info = self.env.reset(seed=seed, options=inner)
        self.t = 0
        self._done = False
        return obs, self._info(dict(info))

    def _info(self, info: dict) -> dict:
        t = self.t
        info["tau"] = self._tau[t].copy()
        info["target_deg"] = self.trajectory.angle_deg[t].copy()
        info["target_dps"] = self.trajectory.velocity_dps[t].copy()
        info["step"] = t
        info.setdefault("true_angle_deg", np.full(self.trajectory.n_joints, np.nan))
        return info

    def step(self, action_kpa):
        """Send a_t; returns (obs_{t+1}, r_{t+1}, False, truncated, info with tau_{t+1})."""
        if self._done:
            raise RuntimeError("TrackingEnv.step called after the episode ended (or before reset); call reset()")
        obs, _, terminated, truncated, info = self.env.step(action_kpa)
        self.t += 1
        n = self.trajectory.n_joints
        obs = np.asarray(obs, dtype=np.float64)
        r = float(task_reward(obs[:n], self.trajectory.angle_deg[self.t], obs[n:2 * n],
                              self.trajectory.velocity_dps[self.t], obs[2 * n:], self.task_cfg))
        at_end = self.t >= self.trajectory.n_steps - 1
        self._done = at_end or bool(truncated) or bool(terminated)
        return obs, r, False, bool(at_end or truncated or terminated), self._info(dict(info))

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()
