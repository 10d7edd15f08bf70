"""Discrete PID with anti-windup, driving each joint's antagonistic muscle pair.

Per joint i (muscles 2i = flexor, 2i+1 = extensor), at control step t with period dt:

    e_t   = theta_hat_{t+1} - theta_t           (the first target of tau_t; the action lands at t+1)
    I_t   = I_{t-1} + e_t dt                    (clamped: never beyond what saturates the output)
    D_t   = lowpass(-(theta_t - theta_{t-1}) / dt)   (derivative on measurement: no kick on steps)
    u_t   = kff (theta_hat_{t+1} - ff_center) + kv omega_hat_{t+1} + kp e_t + ki I_t + kd D_t        [kPa]
    p_f   = floor + max(u_t, 0),   p_e = floor + max(-u_t, 0),   both clamped to [0, p_limit]

`kv` is the feedforward on the target's velocity omega_hat_{t+1} (tau's second block): the effort a moving
target needs that the static map kff does not give (the joint's damping and lag), so the feedback does
not have to wait for an error to build up. Like the target, it is data: it adds no gradient term.

`floor` is the co-contraction both muscles always get (keeps them engaged past the pressure
threshold and stiffens the joint). Anti-windup by clamping: while the error drives the output
past a limit, the integral grows only up to the value that puts the output at that limit, and
the integral term on its own is limited to the effort range.

The step is one pure function over a batch, `pid_forward(law, state, obs, tau) -> (p, state, cache)`,
with its backward `pid_backward` beside it: `PIDController` runs it with a batch of one on the
plant, and the residual controller's imagination (model/actor_critic.py) runs it on decoded
observations and differentiates it. One formula for both, so what the actor learns on is what runs.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np


@dataclass(frozen=True)
class PIDGains:
    """Gains in kPa per degree (kp, kff), kPa/(deg s) (ki), kPa s/deg (kd, kv)."""

    kp: float = 4.0
    ki: float = 4.0
    kd: float = 0.2
    kff: float = 0.0              # static feedforward on the target angle
    kv: float = 0.0               # feedforward on the target's velocity, kPa s/deg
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


@dataclass(frozen=True)
class PIDLaw:
    """What one PID step needs besides its state: gains, sizes, pressure limits (m,) kPa and the period."""

    gains: PIDGains
    n: int                        # joints
    m: int                        # muscles (2 n)
    p_limit: np.ndarray           # (m,) kPa
    dt: float

    @classmethod
    def make(cls, gains: PIDGains, n_joints: int, n_muscles: int, p_limit_kpa, period_s: float = 0.1) -> "PIDLaw":
        if n_muscles != 2 * n_joints:
            raise ValueError(f"the PID drives one antagonistic pair per joint: needs n_muscles = 2 n_joints, "
                             f"got n_joints={n_joints}, n_muscles={n_muscles}")
        p_lim = np.broadcast_to(np.asarray(p_limit_kpa, np.float64), (int(n_muscles),)).copy()
        p_lim.flags.writeable = False
        return cls(gains, int(n_joints), int(n_muscles), p_lim, float(period_s))

    def effort_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) most negative and most positive effort that is still unsaturated."""
        up = self.p_limit[0::2] - self.gains.floor_kpa      # flexor headroom
        dn = self.p_limit[1::2] - self.gains.floor_kpa      # extensor headroom
        return -np.maximum(dn, 0.0), np.maximum(up, 0.0)

    def step(self, state: dict, obs: np.ndarray, tau: np.ndarray):
        """`pid_forward` with this law."""
        return pid_forward(self, state, obs, tau)

    def step_backward(self, cache, dp: np.ndarray, dstate: dict | None = None, obs_dim: int | None = None):
        """`pid_backward` with this law."""
        return pid_backward(self, cache, dp, dstate, obs_dim)

    def effort_step(self, state: dict, obs: np.ndarray, tau: np.ndarray):
        """`effort_forward` with this law."""
        return effort_forward(self, state, obs, tau)

    def effort_step_backward(self, cache, du: np.ndarray, dstate: dict | None = None, obs_dim: int | None = None):
        """`effort_backward` with this law."""
        return effort_backward(self, cache, du, dstate, obs_dim)

    def split(self, u: np.ndarray):
        """`split_forward` with this law."""
        return split_forward(self, u)

    def split_backward(self, cache, dp: np.ndarray) -> np.ndarray:
        """`split_backward` with this law."""
        return split_backward(self, cache, dp)

    def init_state(self, batch: int = 1) -> dict:
        """The state after reset, (B, n) each: no integral, no derivative, no previous angle."""
        z = np.zeros((batch, self.n))
        return {"integral": z, "d_state": z.copy(), "prev_angle": z.copy(), "has_prev": np.zeros((batch, 1), bool)}


STATE_KEYS = ("integral", "d_state", "prev_angle")      # the differentiable part of the state


def pid_forward(law: PIDLaw, state: dict, obs: np.ndarray, tau: np.ndarray):
    """One step for a batch: raw obs (B, 2n + m) and raw tau (B, 2 l n) -> (pressures (B, m) kPa, state, cache)."""
    u, new, c_effort = effort_forward(law, state, obs, tau)
    p, c_split = split_forward(law, u)
    return p, new, (c_effort, c_split)


def pid_backward(law: PIDLaw, cache, dp: np.ndarray, dstate: dict | None = None, obs_dim: int | None = None):
    """Given dL/dp (B, m) and dL/d(new state) (or None), return (dL/dobs (B, obs_dim), dL/d(old state)).

    Only the angle columns of obs get a gradient (the PID reads the angle, and its own finite difference
    for the derivative); the target is data. A clamp that holds passes no gradient.
    """
    c_effort, c_split = cache
    return effort_backward(law, c_effort, split_backward(law, c_split, dp), dstate, obs_dim)


def split_forward(law: PIDLaw, u: np.ndarray):
    """Effort u (B, n) kPa -> pressures (B, m): floor + max(u, 0) on the flexor, floor + max(-u, 0) on the extensor,
    clamped to [0, p_limit]; and the cache."""
    g = law.gains
    p = np.empty((u.shape[0], law.m))
    p[:, 0::2] = g.floor_kpa + np.maximum(u, 0.0)
    p[:, 1::2] = g.floor_kpa + np.maximum(-u, 0.0)
    return np.clip(p, 0.0, law.p_limit), (u, (p > 0.0) & (p < law.p_limit))


def split_backward(law: PIDLaw, cache, dp: np.ndarray) -> np.ndarray:
    """dL/dp (B, m) -> dL/du (B, n)."""
    u, p_free = cache
    dp = np.where(p_free, dp, 0.0)
    return dp[:, 0::2] * (u > 0.0) - dp[:, 1::2] * (u < 0.0)


def effort_forward(law: PIDLaw, state: dict, obs: np.ndarray, tau: np.ndarray):
    """The PID's effort u (B, n) kPa, inside `effort_limits`, before the split into two pressures; state, cache."""
    g, n = law.gains, law.n
    angle = np.asarray(obs, np.float64)[:, :n]                                # (B, n)
    target = np.asarray(tau, np.float64)[:, :n]                               # angle(t+1), (B, n)
    target_vel = np.asarray(tau, np.float64)[:, n:2 * n]                      # velocity(t+1), (B, n)
    e = target - angle
    has_prev = state["has_prev"]                                              # (B, 1)
    d_raw = np.where(has_prev, -(angle - state["prev_angle"]) / law.dt, 0.0)
    d_state = g.d_filter * state["d_state"] + (1.0 - g.d_filter) * d_raw
    lo, hi = law.effort_limits()
    base = g.kff * (target - g.ff_center_deg) + g.kv * target_vel + g.kp * e + g.kd * d_state
    i_prev = state["integral"]
    integral = i_prev + e * law.dt
    src = np.zeros(integral.shape, np.int8)              # where I_t came from, for the backward pass
    if g.ki > 0:
        # Clamping anti-windup: while e drives the output past a limit, the integral may grow
        # only until the output reaches that limit (and is never pulled back by the P term).
        u_try = base + g.ki * integral
        at_hi, at_lo = (u_try > hi) & (e > 0), (u_try < lo) & (e < 0)
        to_hi, to_lo = (hi - base) / g.ki, (lo - base) / g.ki
        integral = np.where(at_hi, np.maximum(i_prev, to_hi), integral)
        integral = np.where(at_lo, np.minimum(i_prev, to_lo), integral)
        src[at_hi | at_lo] = 1                                                # held at I_{t-1}
        src[(at_hi & (to_hi > i_prev)) | (at_lo & (to_lo < i_prev))] = 2      # set to the limit's value
        clipped = (integral < lo / g.ki) | (integral > hi / g.ki)
        integral = np.clip(integral, lo / g.ki, hi / g.ki)   # the integral term alone stays in range
        src[clipped] = 3
    pre = base + g.ki * integral
    u = np.clip(pre, lo, hi)                                                  # (B, n)
    new = {"integral": integral, "d_state": d_state, "prev_angle": angle.copy(),
           "has_prev": np.ones_like(has_prev)}
    return u, new, (has_prev, src, (pre > lo) & (pre < hi))


def effort_backward(law: PIDLaw, cache, du: np.ndarray, dstate: dict | None = None, obs_dim: int | None = None):
    """Given dL/du (B, n) and dL/d(new state) (or None), return (dL/dobs (B, obs_dim), dL/d(old state))."""
    g, n, dt = law.gains, law.n, law.dt
    has_prev, src, u_free = cache
    B = du.shape[0]
    dpre = np.where(u_free, du, 0.0)
    ds = dstate or {}
    di = g.ki * dpre + ds.get("integral", 0.0)
    dbase = dpre.copy()
    de = np.zeros((B, n))
    di_prev = np.zeros((B, n))
    if g.ki > 0:
        di_prev += np.where((src == 0) | (src == 1), di, 0.0)                 # I_t = I_{t-1} + e dt, or held
        de += np.where(src == 0, di * dt, 0.0)
        dbase -= np.where(src == 2, di / g.ki, 0.0)                           # I_t = (limit - base) / ki
    else:
        di_prev += di
        de += di * dt
    de += g.kp * dbase
    dd = g.kd * dbase + ds.get("d_state", 0.0)
    dd_prev = g.d_filter * dd
    dd_raw = np.where(has_prev, (1.0 - g.d_filter) * dd, 0.0)
    dangle = -de - dd_raw / dt + ds.get("prev_angle", 0.0)
    dobs = np.zeros((B, obs_dim or (2 * n + law.m)))
    dobs[:, :n] = dangle
    return dobs, {"integral": di_prev, "d_state": dd_prev, "prev_angle": dd_raw / dt}


class PIDController:
    """PID per joint over (obs, tau_raw); `act` returns (m,) pressures in kPa."""

    def __init__(self, gains: PIDGains, n_joints: int, n_muscles: int, p_limit_kpa, period_s: float = 0.1):
        self.law = PIDLaw.make(gains, n_joints, n_muscles, p_limit_kpa, period_s)
        self.gains = gains
        self.n, self.m = self.law.n, self.law.m
        self.p_limit = self.law.p_limit                                      # (m,)
        self.dt = self.law.dt
        self.reset()

    def reset(self) -> None:
        """Forget the integral, the derivative filter and the last angle."""
        self.state = self.law.init_state(1)

    @property
    def integral(self) -> np.ndarray:
        """(n,) the integral of the error, deg s."""
        return self.state["integral"][0]

    def effort_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(n,) most negative and most positive effort that is still unsaturated."""
        return self.law.effort_limits()

    def act(self, obs, tau_raw) -> np.ndarray:
        """(m,) pressures in kPa for observation obs_t and raw tau_t (targets t+1..t+l)."""
        return split_forward(self.law, self.effort(obs, tau_raw)[None])[0][0]

    def effort(self, obs, tau_raw) -> np.ndarray:
        """(n,) the step's effort u in kPa (before the split into two pressures); advances the state as `act` does."""
        obs = np.asarray(obs, np.float64)[None]
        u, self.state, _ = effort_forward(self.law, self.state, obs, np.asarray(tau_raw, np.float64)[None])
        return u[0]
