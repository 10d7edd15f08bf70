"""A user's hard angle range: the target range widened by 10 deg, and at least the calibrated reach + 5 deg.

`users.ranges.apply_profile` writes it into the config (`env.hard_min_deg`, `env.hard_max_deg`), so
the env factory builds the user's frame from the config alone (envs/user_frame.py).
"""
from __future__ import annotations

from .profile import load_profile

SAFE_MARGIN_DEG = 10.0          # hard range = the user's target range widened by this (as envs/safety.py) ...
REACH_MARGIN_DEG = 5.0          # ... and on a rig at least the calibrated reachable range widened by this


def hard_range(user: str, target: tuple[float, float]) -> tuple[float, float]:
    """The hard angle range of `user`'s profile for a target range (`hard_range_from`)."""
    return hard_range_from(load_profile(user).reachable_range_deg, target)


def hard_range_from(reach: tuple[float, float], target: tuple[float, float]) -> tuple[float, float]:
    """The target range widened by 10 deg, and at least the calibrated reachable range (where the
    user's limit was seen to drive the joint) plus 5 deg."""
    r_lo, r_hi = reach
    return (min(target[0] - SAFE_MARGIN_DEG, r_lo - REACH_MARGIN_DEG),
            max(target[1] + SAFE_MARGIN_DEG, r_hi + REACH_MARGIN_DEG))
