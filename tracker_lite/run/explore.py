"""Exploratory behaviours for the prefill phase: random pressures and a noisy PID.

Both return pressures in kPa within [0, p_limit]; the collector stores the action actually applied.
"""
from __future__ import annotations

import numpy as np


class RandomPressures:
    """Piecewise-constant random pressures, each held for 1-10 control steps."""

    def __init__(self, rng: np.random.Generator, m: int, p_limit_kpa: float) -> None:
        self.rng, self.m, self.p_limit = rng, m, p_limit_kpa
        self.reset()

    def reset(self) -> None:
        self.hold, self.p = 0, np.zeros(self.m)

    def act(self, obs, tau_raw) -> np.ndarray:
        if self.hold <= 0:
            self.p = self.rng.uniform(0.0, self.p_limit, self.m)
            self.hold = int(self.rng.integers(1, 11))
        self.hold -= 1
        return self.p.copy()


class NoisyController:
    """Any controller plus Gaussian pressure noise (sigma as a fraction of the limit), clipped."""

    def __init__(self, inner, rng: np.random.Generator, p_limit_kpa: float, sigma: float = 0.1) -> None:
        self.inner, self.rng, self.p_limit, self.sigma = inner, rng, p_limit_kpa, sigma

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs, tau_raw) -> np.ndarray:
        p = np.asarray(self.inner.act(obs, tau_raw), np.float64)
        p = p + self.rng.normal(0.0, self.sigma * self.p_limit, p.shape)
        return np.clip(p, 0.0, self.p_limit)
