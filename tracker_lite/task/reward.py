"""The paper's reward (section III-D) and its tracking metric, the MSE in deg^2.

    r_t = -sum_i [ ((theta_i - theta_hat_i) / alpha)^2 + I_i / beta ] - sum_j (p_j / gamma)^2

theta in degrees (alpha = 40), I_i = 1 when the actual and the target angular velocity of joint
i have opposite signs (strictly: their product is negative), p_j the measured pressure of
muscle j in the wire unit 0.1 kPa, so p[0.1 kPa] = 10 * p[kPa].
"""
from __future__ import annotations

import numpy as np

KPA_TO_WIRE = 10.0                   # 1 kPa = 10 units of 0.1 kPa


def reward_terms(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg):
    """The reward's three costs (>= 0): tracking and wrong-way (..., n) per joint, effort (..., m) per muscle.

    Inputs: (..., n) angles/velocities and (..., m) pressures (kPa).
    """
    angle_deg, target_deg = np.asarray(angle_deg, np.float64), np.asarray(target_deg, np.float64)
    vel_dps, target_vel_dps = np.asarray(vel_dps, np.float64), np.asarray(target_vel_dps, np.float64)
    p_wire = np.asarray(pressure_kpa, np.float64) * KPA_TO_WIRE
    if not (angle_deg.shape == target_deg.shape == vel_dps.shape == target_vel_dps.shape):
        raise ValueError(f"angle/target/velocity shapes differ: {angle_deg.shape}, {target_deg.shape}, "
                         f"{vel_dps.shape}, {target_vel_dps.shape}")
    track = ((angle_deg - target_deg) / task_cfg.alpha) ** 2                 # (..., n)
    wrong_way = (vel_dps * target_vel_dps < 0).astype(np.float64) / task_cfg.beta
    effort = (p_wire / task_cfg.gamma) ** 2                                 # (..., m)
    return track, wrong_way, effort


def reward(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg) -> np.ndarray:
    """Reward of (..., n) angles/velocities and (..., m) pressures (kPa); returns shape (...)."""
    track, wrong_way, effort = reward_terms(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg)
    return -(track + wrong_way).sum(-1) - effort.sum(-1)


def reward_with_grads(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg):
    """`reward` and its derivatives by the angles (..., n) and the pressures (..., m), in float64.

    The wrong-way indicator is piecewise constant: it has no derivative by the velocities.
    """
    r = reward(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg)
    d_angle = -2.0 * (np.asarray(angle_deg, np.float64) - np.asarray(target_deg, np.float64)) / task_cfg.alpha ** 2
    d_pressure = -2.0 * (KPA_TO_WIRE / task_cfg.gamma) ** 2 * np.asarray(pressure_kpa, np.float64)
    return r, d_angle, d_pressure


def mse(angle_deg, target_deg) -> float:
    """Mean squared angle error in deg^2 over all steps and joints (paper, eq. in section IV-C)."""
    a, b = np.asarray(angle_deg, np.float64), np.asarray(target_deg, np.float64)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"mse needs two equal, non-empty shapes, got {a.shape} and {b.shape}")
    return float(np.mean((a - b) ** 2))


def reward_parts(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg) -> dict[str, float]:
    """The reward's three terms, each a mean per step (negative; they sum to the mean reward).

    Inputs as for `reward`, with a leading time axis: (T, n) angles and velocities, (T, m) pressures.
    The paper's reward trades tracking against pressure: at alpha = 40 deg and gamma = 50,000 (0.1 kPa),
    200 kPa on one muscle costs as much as a steady 1.6 deg error, so the reward's optimum is not the
    least-MSE controller, and a fitting that needs more pressure moves it.
    """
    track, wrong_way, effort = reward_terms(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg)
    return {"track": float(-track.sum(-1).mean()), "wrong_way": float(-wrong_way.sum(-1).mean()),
            "effort": float(-effort.sum(-1).mean())}


def error_parts(angle_deg, target_deg, target_vel_dps, still_dps: float = 2.0) -> dict[str, float]:
    """Where an episode's MSE (deg^2) comes from; (T,) or (T, n) angle, target and target velocity.

    - offset2: the squared mean error (a steady offset);
    - fast: half the mean squared step-to-step change of the error, the part of its variance that is
      white from step to step (sensor noise, jitter of the commands); a slow offset or lag adds ~0;
    - held / moving: the MSE's shares from steps where the target is held (|velocity| < still_dps)
      and where it moves; they sum to the MSE;
    - held_bias: the mean error (deg) while the target is held, signed (+: past the target).
    """
    e = np.asarray(angle_deg, np.float64) - np.asarray(target_deg, np.float64)
    e = e.reshape(len(e), -1)                                              # (T, n)
    if e.shape[0] < 2:
        raise ValueError(f"error_parts needs at least 2 steps, got {e.shape[0]}")
    held = np.abs(np.asarray(target_vel_dps, np.float64)).reshape(e.shape) < still_dps
    return {"mse": float(np.mean(e ** 2)), "offset2": float(np.mean(e.mean(0) ** 2)),
            "fast": float(np.mean(np.diff(e, axis=0) ** 2) / 2),
            "held": float(np.sum(e[held] ** 2) / e.size), "moving": float(np.sum(e[~held] ** 2) / e.size),
            "held_bias": float(e[held].mean()) if held.any() else float("nan")}
