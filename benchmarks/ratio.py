"""The headline ratio of the tables: Tracker's mean MSE over the tuned PID's, with its standard error.

    ratio = mean over seeds s and trajectories i of T[s, i]  /  mean over i of P[(s,) i]

Its standard error comes from a paired bootstrap: seeds and trajectories are drawn with
replacement, the same trajectories for both controllers (a hard trajectory is hard for both),
so the spread covers the choice of trajectories and the training seeds, not the pairing.
"""
from __future__ import annotations

import numpy as np


def ratio_with_se(tracker, pid, draws: int = 4000, seed: int = 0) -> tuple[float, float]:
    """(ratio of mean MSEs, its bootstrap standard error); tracker (S, N), pid (N,) or (S, N)."""
    t = np.atleast_2d(np.asarray(tracker, np.float64))                     # (S, N)
    p = np.asarray(pid, np.float64)
    p = np.broadcast_to(p if p.ndim == 2 else p[None], t.shape)            # (S, N)
    if t.size == 0 or not np.all(np.isfinite(t)) or not np.all(np.isfinite(p)):
        raise ValueError(f"ratio_with_se needs finite, non-empty MSEs, got shapes {t.shape} and {p.shape}")
    S, N = t.shape
    rng = np.random.default_rng(seed)
    si = rng.integers(0, S, size=(draws, S))                               # (draws, S)
    ti = rng.integers(0, N, size=(draws, N))                               # (draws, N)
    num = t[si[:, :, None], ti[:, None, :]].mean(axis=(1, 2))              # (draws,)
    den = p[si[:, :, None], ti[:, None, :]].mean(axis=(1, 2))
    return float(t.mean() / p.mean()), float(np.std(num / den, ddof=1))


def fmt_ratio(ratio: float, se: float) -> str:
    return f"{ratio:.2f} +/- {se:.2f}"
