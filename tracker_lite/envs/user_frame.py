"""A calibrated user's view of any env: angles in the calibration frame, the user's range and limits.

The frame is data the caller hands over (the config's `env.user`, `env.zero_offset_deg`, the
target range `task.angle_min_deg .. angle_max_deg` and the hard range `env.hard_min_deg ..
env.hard_max_deg`, all set from the user's profile by `users.ranges.apply_profile`):
- every measured angle has the user's sensor zero offset subtracted;
- `angle_range_deg` is the user's target range, and evaluation suites are clipped into it;
- `safe_range_deg` is the hard range the safety supervisor (and ARM on the rig) enforces.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .safety import SAFE_MARGIN_DEG


def user_ranges(cfg) -> tuple[tuple[float, float], tuple[float, float]]:
    """(target range, hard range) of a user's config; the hard range defaults to the target +- 10 deg."""
    lo, hi = float(cfg.task.angle_min_deg), float(cfg.task.angle_max_deg)
    h_lo, h_hi = float(cfg.env.hard_min_deg), float(cfg.env.hard_max_deg)
    if h_lo == h_hi == 0.0:
        return (lo, hi), (lo - SAFE_MARGIN_DEG, hi + SAFE_MARGIN_DEG)
    return (lo, hi), (h_lo, h_hi)


def frame_record(cfg) -> dict | None:
    """The angle frame of a --user run (zero offset and its source) for config.json, logs and summaries."""
    if not getattr(cfg.env, "user", ""):
        return None
    return {"user": cfg.env.user, "zero_offset_deg": float(cfg.env.zero_offset_deg),
            "source": cfg.env.zero_offset_source or f"calibration/{cfg.env.user}.json"}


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
