"""Exploratory behaviours for the prefill phase: random pressures and a noisy PID.

Both return pressures in kPa within [0, p_limit]; the collector stores the action actually applied.
With `envelope` (obs, kPa) -> kPa (the range gate's, envs/range_gate.within), a draw is moved inside the
gate's envelope before it is sent, so exploration never asks for a swing the safety supervisor would cut.
"""
from __future__ import annotations

import numpy as np


class RandomPressures:
    """Piecewise-constant random pressures, each held for 1-10 control steps."""

    def __init__(self, rng: np.random.Generator, m: int, p_limit_kpa: float, envelope=None) -> None:
        self.rng, self.m, self.p_limit, self.envelope = rng, m, p_limit_kpa, envelope
        self.reset()

    def reset(self) -> None:
        self.hold, self.p = 0, np.zeros(self.m)

    def act(self, obs, tau_raw) -> np.ndarray:
        if self.hold <= 0:
            self.p = self.rng.uniform(0.0, self.p_limit, self.m)
            self.hold = int(self.rng.integers(1, 11))
        self.hold -= 1
        return self.p.copy() if self.envelope is None else self.envelope(obs, self.p)


class NoisyController:
    """Any controller plus Gaussian pressure noise (sigma as a fraction of the limit), clipped."""

    def __init__(self, inner, rng: np.random.Generator, p_limit_kpa: float, sigma: float = 0.1,
                 envelope=None) -> None:
        self.inner, self.rng, self.p_limit, self.sigma, self.envelope = inner, rng, p_limit_kpa, sigma, envelope

    def reset(self) -> None:
        self.inner.reset()

    def act(self, obs, tau_raw) -> np.ndarray:
        p = np.asarray(self.inner.act(obs, tau_raw), np.float64)
        p = np.clip(p + self.rng.normal(0.0, self.sigma * self.p_limit, p.shape), 0.0, self.p_limit)
        return p if self.envelope is None else self.envelope(obs, p)
