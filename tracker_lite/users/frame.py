"""A calibrated user's view of any env: angles in the calibration frame, the user's range and limits.

`make_user_env(cfg, port, seed)` is what `envs.factory.make_env_for` builds when the config
names a user (`cfg.env.user`, set from `calibration/<user>.json` by `apply_profile`):
- every measured angle has the user's sensor zero offset subtracted (`cfg.env.zero_offset_deg`);
- `angle_range_deg` is the user's target range (`cfg.task.angle_min_deg .. angle_max_deg`, the
  reachable range clipped as `apply_profile` set it), and the finger suite is clipped into it;
- pressures are limited by `cfg.env.p_limit_kpa` (the user's limit) in the env, in the safety
  wrapper and, on the rig, in ARM; the hard angle range (`safe_range_deg`: the safety wrapper, and
  ARM on the rig, shifted into the sensor's frame) also covers the calibrated reachable range
  (`hard_range`), so exploring at the user's limit does not trip it. The profile must exist.
"""
from __future__ import annotations

from typing import Any

import numpy as np

SAFE_MARGIN_DEG = 10.0          # hard range = the user's target range widened by this (as envs/safety.py) ...
REACH_MARGIN_DEG = 5.0          # ... and on a rig at least the calibrated reachable range widened by this


class UserFrame:
    """Subtract a zero offset from the angle readings of `env`; report the user's ranges."""

    clip_suite_to_range = True      # evaluation suites are clipped into the user's range, not refused

    def __init__(self, env, zero_offset_deg: float, angle_range_deg: tuple[float, float],
                 safe_range_deg: tuple[float, float] | None = None):
        off = float(zero_offset_deg)
        lo, hi = float(angle_range_deg[0]), float(angle_range_deg[1])
        if not (np.isfinite(off) and np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"zero offset {zero_offset_deg!r} and range {angle_range_deg!r}: must be finite, lo < hi")
        self.env, self.zero_offset_deg = env, off
        self.n = int(env.n_joints)
        self._range = (lo, hi)
        self._safe = tuple(safe_range_deg) if safe_range_deg is not None else (lo - SAFE_MARGIN_DEG, hi + SAFE_MARGIN_DEG)

    def __getattr__(self, name: str) -> Any:          # n_joints, period_s, p_limit_kpa, vent, spaces ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def angle_range_deg(self) -> tuple[float, float]:
        return self._range

    @property
    def safe_range_deg(self) -> tuple[float, float]:
        return self._safe

    def _fix(self, obs) -> np.ndarray:
        obs = np.array(obs, dtype=np.float64)           # (2n + m,)
        obs[:self.n] -= self.zero_offset_deg
        return obs

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        return self._fix(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._fix(obs), reward, terminated, truncated, info

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


def hard_range(user: str, target: tuple[float, float]) -> tuple[float, float]:
    """The rig's hard angle range for a user: the target range widened by 10 deg, and at least the
    calibrated reachable range (where the user's limit was seen to drive the joint) plus 5 deg."""
    from .profile import load_profile
    r_lo, r_hi = load_profile(user).reachable_range_deg
    return (min(target[0] - SAFE_MARGIN_DEG, r_lo - REACH_MARGIN_DEG),
            max(target[1] + SAFE_MARGIN_DEG, r_hi + REACH_MARGIN_DEG))


def make_user_env(cfg, port: str | None = None, seed: int | None = None):
    """The simulator or the rig on `port`, in the user's frame with the user's range and limits."""
    off = float(cfg.env.zero_offset_deg)
    lo, hi = float(cfg.task.angle_min_deg), float(cfg.task.angle_max_deg)
    safe = hard_range(cfg.env.user, (lo, hi))          # needs calibration/<user>.json
    if port is None:
        from ..envs import make_env
        return UserFrame(make_env(cfg.env, 0 if seed is None else int(seed)), off, (lo, hi), safe)
    from ..envs.safety import SafetyWrapper
    from ..hw.rig_env import open_rig_env
    rig = open_rig_env(port, cfg, angle_range_deg=(lo + off, hi + off), safe_range_deg=(safe[0] + off, safe[1] + off))
    return SafetyWrapper(UserFrame(rig, off, (lo, hi), safe))
