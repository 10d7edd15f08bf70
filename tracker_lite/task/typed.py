"""The typed set: two seeded trajectories of each kind of target, inside a range, for figures split by type.

A mean over a suite hides where a controller loses; these five kinds are the ones a PID and Tracker
differ on (docs/results.md, the error split):

    steps          a staircase up and one down
    holds          a constant target, scored after a 2 s approach from rest (HOLD_APPROACH steps)
    slow reaches   slow minimum-jerk moves, the rehabilitation exercise
    ramps          10 and 20 deg/s triangles
    fast sines     1.5 s and 1 s periods

They are generated from a fixed seed, never read from the suites' files (which train nothing either).
"""
from __future__ import annotations

import numpy as np

from . import generate as g
from .trajectory import Trajectory, from_angles

TYPES = ("steps", "holds", "slow reaches", "ramps", "fast sines")
HOLD_APPROACH = 20                 # steps of a hold trajectory before it is scored (the approach from rest)


def typed_trajectories(lo: float, hi: float, seed: int = 2026, n_steps: int = 200) -> dict[str, list[Trajectory]]:
    """Two seeded trajectories of each type inside [lo, hi], in TYPES order."""
    rng = np.random.default_rng(seed)
    span, mid = hi - lo, 0.5 * (lo + hi)
    return {
        "steps": [g.staircase(n_steps, lo + 0.1 * span, hi - 0.1 * span, 0.15 * span, 25, mid, name="steps_up"),
                  g.staircase(n_steps, lo + 0.1 * span, hi - 0.1 * span, -0.2 * span, 30, mid, name="steps_down")],
        "holds": [from_angles(f"hold_{q:g}", np.full(n_steps, lo + q * span), source=f"hold({lo + q * span:g})")
                  for q in (0.3, 0.7)],
        "slow reaches": [g.human_like(rng, n_steps, "slow", lo, hi, name=f"slow_reach_{i}") for i in range(2)],
        "ramps": [g.constant_velocity(n_steps, lo + 0.15 * span, hi - 0.15 * span, 10.0, start_deg=mid,
                                      name="ramp_10dps"),
                  g.constant_velocity(n_steps, lo + 0.15 * span, hi - 0.15 * span, 20.0, start_deg=mid,
                                      name="ramp_20dps")],
        "fast sines": [g.sine(n_steps, mid, 0.3 * span, 1.5, name="sine_1.5s"),
                       g.sine(n_steps, mid, 0.2 * span, 1.0, name="sine_1s")],
    }


SELECTION_SEED = 7                 # the selection set's slow reaches; the typed set's are drawn from 2026
SELECTION_STEPS = 150


def selection_trajectories(lo: float, hi: float, seed: int = SELECTION_SEED,
                           n_steps: int = SELECTION_STEPS) -> dict[str, list[Trajectory]]:
    """The set the residual's evidence is gathered on (model/evidence.py): the typed set's moving kinds with other
    sizes, speeds and periods than the typed set's (which scores it): steps of random sizes, ramps slower and faster,
    sines of other periods; holds are left out, where the residual is exactly 0."""
    rng = np.random.default_rng(seed)
    span, mid = hi - lo, 0.5 * (lo + hi)
    return {
        "steps": [g.random_steps(rng, n_steps, lo + 0.1 * span, hi - 0.1 * span, 0.05 * span, 0.3 * span, 8, 20,
                                 name=f"sel_steps_{i}") for i in range(2)],
        "slow reaches": [g.human_like(rng, n_steps, "slow", lo, hi, name="sel_slow_reach")],
        "ramps": [g.constant_velocity(n_steps, lo + 0.2 * span, hi - 0.2 * span, v, start_deg=mid,
                                      name=f"sel_ramp_{v:g}dps") for v in (7.0, 25.0)],
        "fast sines": [g.sine(n_steps, mid, 0.25 * span, 1.25, name="sel_sine_1.25s"),
                       g.sine(n_steps, mid, 0.15 * span, 0.8, name="sel_sine_0.8s")],
    }


def scored_from(kind: str) -> int:
    """The first step a trajectory of `kind` is scored at (after the approach for holds, else 1)."""
    return HOLD_APPROACH if kind == "holds" else 1
