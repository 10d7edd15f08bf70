"""Target trajectories for imagination: tau windows drawn at random from the training set.

Tracker never predicts tau: each imagined rollout reads its targets from a trajectory drawn
from the training set, aligned step by step with the imagined states.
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
        windows = [normalise_tau(tau_windows(tr, cfg.task.lookahead), cfg.task) for tr in trajectories]
        self.dim = windows[0].shape[-1]
        self.lengths = np.array([len(w) for w in windows])             # (n_traj,)
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        self.flat = np.concatenate(windows).astype(np.float32)          # (sum T, tau), all windows end to end

    def sample(self, rng: np.random.Generator, n: int, length: int) -> np.ndarray:
        """(n, length, tau) windows: each row one trajectory from a random offset (held at the end).

        One gather for all rows: a Python loop over rows costs more than the copy at 64+ starts.
        """
        picks = rng.integers(0, len(self.lengths), size=n)              # (n,)
        lens = self.lengths[picks]
        starts = rng.integers(0, np.maximum(1, lens - length + 1))      # (n,) one offset per row
        steps = np.minimum(starts[:, None] + np.arange(length), lens[:, None] - 1)   # (n, length)
        return self.flat[self.offsets[picks][:, None] + steps]
