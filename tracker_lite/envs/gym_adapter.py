"""Optional adapter from FingerEnv to `gymnasium.Env` (install the `gym` extra).

This module imports without gymnasium; `make_gym_env` imports it when called and raises a
clear error when it is missing.
"""
from __future__ import annotations

from typing import Any

import numpy as np

_CLASS = None


def _adapter_class():
    """Build (once) the gymnasium.Env subclass; gymnasium is imported only here."""
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    try:
        import gymnasium
        from gymnasium import spaces
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("gymnasium is not installed: pip install 'tracker-lite[gym]'") from e

    class GymFingerEnv(gymnasium.Env):
        """gymnasium view of a FingerEnv: float64 Box spaces in the env's units (deg, deg/s, kPa)."""

        metadata = {"render_modes": [], "render_fps": 10}

        def __init__(self, env):
            super().__init__()
            self.env = env
            o, a = env.observation_space, env.action_space
            self.observation_space = spaces.Box(low=o.low.astype(np.float64), high=o.high.astype(np.float64),
                                                dtype=np.float64)
            self.action_space = spaces.Box(low=a.low.astype(np.float64), high=a.high.astype(np.float64),
                                           dtype=np.float64)
            self.render_mode = None

        def reset(self, *, seed: int | None = None, options: dict | None = None):
            super().reset(seed=seed)
            obs, info = self.env.reset(seed=seed, options=options)
            return obs, info

        def step(self, action):
            return self.env.step(action)

        def render(self):
            return None

    _CLASS = GymFingerEnv
    return _CLASS


def make_gym_env(cfg=None, seed: int = 0, **overrides: Any):
    """A gymnasium.Env over make_env(cfg, seed); needs the `gym` extra."""
    from .finger_env import make_env
    return _adapter_class()(make_env(cfg, seed=seed, **overrides))
