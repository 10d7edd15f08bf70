"""Target trajectories for imagination: tau windows drawn at random from the training set.

Tracker never predicts tau: each imagined rollout reads its targets from a trajectory drawn
from the training set, aligned step by step with the imagined states (DESIGN.md section 2).
"""
from __future__ import annotations

import numpy as np

from ..config import Config
from ..task.tau import normalise_tau, tau_windows
from ..task.trajectory import Trajectory


class TauBank:
    """All training trajectories' normalised tau windows, for fast (N, H+1) sampling."""

    def __init__(self, trajectories: list[Trajectory], cfg: Config) -> None:
        if not trajectories:
            raise ValueError("TauBank needs at least one training trajectory")
        self.windows = [normalise_tau(tau_windows(tr, cfg.task.lookahead), cfg.task) for tr in trajectories]
        self.dim = self.windows[0].shape[-1]

    def sample(self, rng: np.random.Generator, n: int, length: int) -> np.ndarray:
        """(n, length, tau) windows: each row one trajectory from a random offset (held at the end)."""
        out = np.empty((n, length, self.dim), np.float32)
        picks = rng.integers(0, len(self.windows), size=n)
        for i, j in enumerate(picks):
            w = self.windows[j]                                  # (T, tau)
            start = int(rng.integers(0, max(1, len(w) - length + 1)))
            idx = np.minimum(np.arange(start, start + length), len(w) - 1)
            out[i] = w[idx]
        return out
