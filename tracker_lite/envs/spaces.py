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
