"""Gymnasium-style space descriptions without depending on gymnasium."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """A box of real values, with a name and unit per dimension (for tables and checks)."""

    low: np.ndarray
    high: np.ndarray
    names: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(np.shape(self.low))

    def contains(self, x: np.ndarray) -> bool:
        x = np.asarray(x)
        return x.shape == self.shape and bool(np.all(np.isfinite(x))) and bool(
            np.all(x >= self.low) and np.all(x <= self.high))

    def describe(self) -> str:
        rows = [f"{n:>12s} [{u}] in [{lo:g}, {hi:g}]" for n, u, lo, hi in zip(self.names, self.units, self.low, self.high)]
        return "\n".join(rows)


def action_to_kpa(action: np.ndarray, p_limit_kpa: float) -> np.ndarray:
    """The action space [-1, 1] -> pressures [0, p_limit] kPa; non-finite values become 0 kPa (vented)."""
    a = np.nan_to_num(np.asarray(action, np.float64), nan=-1.0, posinf=-1.0, neginf=-1.0)
    return (np.clip(a, -1.0, 1.0) + 1.0) * 0.5 * p_limit_kpa


def kpa_to_action(p_kpa: np.ndarray, p_limit_kpa: float) -> np.ndarray:
    """Pressures [0, p_limit] kPa -> the action space [-1, 1] (float32, as the replay stores it)."""
    return (np.clip(np.asarray(p_kpa, np.float64) / p_limit_kpa, 0.0, 1.0) * 2.0 - 1.0).astype(np.float32)
