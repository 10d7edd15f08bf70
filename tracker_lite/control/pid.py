"""Discrete PID with anti-windup, driving each joint's antagonistic muscle pair.

Per joint i (muscles 2i = flexor, 2i+1 = extensor), at control step t with period dt:

    e_t   = theta_hat_{t+1} - theta_t           (the first target of tau_t; the action lands at t+1)
    I_t   = I_{t-1} + e_t dt                    (clamped: never beyond what saturates the output)
    D_t   = lowpass(-(theta_t - theta_{t-1}) / dt)   (derivative on measurement: no kick on steps)
    u_t   = kff (theta_hat_{t+1} - ff_center) + kp e_t + ki I_t + kd D_t        [kPa]
    p_f   = floor + max(u_t, 0),   p_e = floor + max(-u_t, 0),   both clamped to [0, p_limit]

`floor` is the co-contraction both muscles always get (keeps them engaged past the pressure
threshold and stiffens the joint). Anti-windup by clamping: while the error drives the output
past a limit, the integral grows only up to the value that puts the output at that limit, and
the integral term on its own is limited to the effort range.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class PIDGains:
    """Gains in kPa per degree (kp, kff), kPa/(deg s) (ki), kPa s/deg (kd)."""

    kp: float = 4.0
    ki: float = 4.0
    kd: float = 0.2
    kff: float = 0.0              # static feedforward on the target angle
    ff_center_deg: float = 0.0    # angle the joint holds with both muscles at the floor
    floor_kpa: float = 20.0       # co-contraction floor
    d_filter: float = 0.5         # derivative low-pass: D <- a D + (1 - a) D_raw, a in [0, 1)

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v):
                raise ValueError(f"PID gain {f.name}={v} is not finite")
        if not 0 <= self.d_filter < 1:
            raise ValueError(f"PID d_filter={self.d_filter} must be in [0, 1)")
        if self.floor_kpa < 0:
            raise ValueError(f"PID floor_kpa={self.floor_kpa} must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PIDGains":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown PID gain keys {sorted(unknown)}: expected {sorted(known)}")
        return cls(**{k: float(v) for k, v in d.items()})

    def replace(self, **kw) -> "PIDGains":
        return replace(self, **kw)


class PIDController:
    """PID per joint over (obs, tau_raw); `act` returns (m,) pressures in kPa."""

    def __init__(self, gains: PIDGains, n_joints: int, n_muscles: int, p_limit_kpa, period_s: float = 0.1):
        if n_muscles != 2 * n_joints:
            raise ValueError(f"the PID drives one antagonistic pair per joint: needs n_muscles = 2 n_joints, "
                             f"got n_joints={n_joints}, n_muscles={n_muscles}")
        self.gains = gains
        self.n, self.m = int(n_joints), int(n_muscles)
        self.p_limit = np.broadcast_to(np.asarray(p_limit_kpa, np.float64), (self.m,)).copy()   # (m,)
        self.dt = float(period_s)
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the derivative filter and the last angle."""
        self.integral = np.zeros(self.n)
        self.d_state = np.zeros(self.n)
        self.prev_angle: np.ndarray | None = None

    def effort_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) most negative and most positive effort that is still unsaturated."""
        g = self.gains
        up = self.p_limit[0::2] - g.floor_kpa       # flexor headroom
        dn = self.p_limit[1::2] - g.floor_kpa       # extensor headroom
        return -np.maximum(dn, 0.0), np.maximum(up, 0.0)

    def act(self, obs, tau_raw) -> np.ndarray:
        """(m,) pressures in kPa for observation obs_t and raw tau_t (targets t+1..t+l)."""
        g, n = self.gains, self.n
        obs = np.asarray(obs, np.float64)
        angle = obs[:n]                                                      # (n,)
        target = np.asarray(tau_raw, np.float64)[:n]                         # angle(t+1), (n,)
        e = target - angle
        if self.prev_angle is None:
            d_raw = np.zeros(n)
        else:
            d_raw = -(angle - self.prev_angle) / self.dt
        self.prev_angle = angle.copy()
        self.d_state = g.d_filter * self.d_state + (1.0 - g.d_filter) * d_raw
        lo, hi = self.effort_limits()
        base = g.kff * (target - g.ff_center_deg) + g.kp * e + g.kd * self.d_state
        integral = self.integral + e * self.dt
        if g.ki > 0:
            # Clamping anti-windup: while e drives the output past a limit, the integral may grow
            # only until the output reaches that limit (and is never pulled back by the P term).
            u_try = base + g.ki * integral
            integral = np.where((u_try > hi) & (e > 0), np.maximum(self.integral, (hi - base) / g.ki), integral)
            integral = np.where((u_try < lo) & (e < 0), np.minimum(self.integral, (lo - base) / g.ki), integral)
            integral = np.clip(integral, lo / g.ki, hi / g.ki)   # the integral term alone stays in range
        self.integral = integral
        u = np.clip(base + g.ki * self.integral, lo, hi)                     # (n,)
        p = np.empty(self.m)
        p[0::2] = g.floor_kpa + np.maximum(u, 0.0)
        p[1::2] = g.floor_kpa + np.maximum(-u, 0.0)
        return np.clip(p, 0.0, self.p_limit)
