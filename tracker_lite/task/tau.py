"""The tau window: what the agent is told about the target's near future.

tau_t holds the target angle and angular velocity of every joint for steps t+1 .. t+l
(paper section III-C, l = `task.lookahead`). Row layout, for n joints:

    [angle(t+1) (n), vel(t+1) (n), angle(t+2) (n), vel(t+2) (n), ..., angle(t+l), vel(t+l)]

Past the end of the trajectory the window is padded by holding the last angle with zero
velocity: "stay where the trajectory ends".
"""
from __future__ import annotations

import functools

import numpy as np

from .trajectory import Trajectory


def tau_windows(traj: Trajectory, lookahead: int) -> np.ndarray:
    """(T, 2*l*n) float64 windows in raw units (deg, deg/s); row t covers steps t+1..t+l."""
    if lookahead < 1:
        raise ValueError(f"lookahead must be >= 1, got {lookahead}")
    T, n = traj.angle_deg.shape
    pad_a = np.repeat(traj.angle_deg[-1:], lookahead, axis=0)               # (l, n)
    angle = np.concatenate([traj.angle_deg, pad_a], axis=0)                 # (T+l, n)
    vel = np.concatenate([traj.velocity_dps, np.zeros((lookahead, n))], axis=0)
    out = np.empty((T, lookahead, 2, n), dtype=np.float64)                  # (T, l, [angle|vel], n)
    for k in range(1, lookahead + 1):
        out[:, k - 1, 0] = angle[k:k + T]
        out[:, k - 1, 1] = vel[k:k + T]
    return out.reshape(T, 2 * lookahead * n)


def tau_scale(task_cfg, n_joints: int) -> np.ndarray:
    """(2*l*n,) divisors: angle_scale_deg for angle entries, velocity_scale_dps for velocities; read-only
    and made once per setting (every control step normalises its tau)."""
    return _tau_scale(task_cfg.angle_scale_deg, task_cfg.velocity_scale_dps, task_cfg.lookahead, n_joints)


@functools.lru_cache(maxsize=32)
def _tau_scale(angle_scale: float, velocity_scale: float, lookahead: int, n_joints: int) -> np.ndarray:
    one = np.concatenate([np.full(n_joints, angle_scale), np.full(n_joints, velocity_scale)])
    out = np.tile(one, lookahead)
    out.flags.writeable = False
    return out


def normalise_tau(tau_raw: np.ndarray, task_cfg) -> np.ndarray:
    """float32 tau with angles / angle_scale_deg and velocities / velocity_scale_dps (as the observation)."""
    tau_raw = np.asarray(tau_raw, dtype=np.float64)
    D = tau_raw.shape[-1]
    l = task_cfg.lookahead
    if D % (2 * l):
        raise ValueError(f"tau has {D} entries per row, not a multiple of 2*lookahead = {2 * l}")
    return (tau_raw / tau_scale(task_cfg, D // (2 * l))).astype(np.float32)
