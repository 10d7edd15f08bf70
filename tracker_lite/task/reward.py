"""The paper's reward (section III-D) and its tracking metric, the MSE in deg^2.

    r_t = -sum_i [ ((theta_i - theta_hat_i) / alpha)^2 + I_i / beta ] - sum_j (p_j / gamma)^2

theta in degrees (alpha = 40), I_i = 1 when the actual and the target angular velocity of joint
i have opposite signs (strictly: their product is negative), p_j the measured pressure of
muscle j in the wire unit 0.1 kPa (DESIGN.md section 2), so p[0.1 kPa] = 10 * p[kPa].
"""
from __future__ import annotations

import numpy as np

KPA_TO_WIRE = 10.0                   # 1 kPa = 10 units of 0.1 kPa


def reward(angle_deg, target_deg, vel_dps, target_vel_dps, pressure_kpa, task_cfg) -> np.ndarray:
    """Reward of (..., n) angles/velocities and (..., m) pressures (kPa); returns shape (...)."""
    angle_deg, target_deg = np.asarray(angle_deg, np.float64), np.asarray(target_deg, np.float64)
    vel_dps, target_vel_dps = np.asarray(vel_dps, np.float64), np.asarray(target_vel_dps, np.float64)
    p_wire = np.asarray(pressure_kpa, np.float64) * KPA_TO_WIRE
    if not (angle_deg.shape == target_deg.shape == vel_dps.shape == target_vel_dps.shape):
        raise ValueError(f"angle/target/velocity shapes differ: {angle_deg.shape}, {target_deg.shape}, "
                         f"{vel_dps.shape}, {target_vel_dps.shape}")
    track = ((angle_deg - target_deg) / task_cfg.alpha) ** 2                 # (..., n)
    wrong_way = (vel_dps * target_vel_dps < 0).astype(np.float64) / task_cfg.beta
    effort = (p_wire / task_cfg.gamma) ** 2                                 # (..., m)
    return -(track + wrong_way).sum(-1) - effort.sum(-1)


def mse(angle_deg, target_deg) -> float:
    """Mean squared angle error in deg^2 over all steps and joints (paper, eq. in section IV-C)."""
    a, b = np.asarray(angle_deg, np.float64), np.asarray(target_deg, np.float64)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"mse needs two equal, non-empty shapes, got {a.shape} and {b.shape}")
    return float(np.mean((a - b) ** 2))
