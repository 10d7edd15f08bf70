"""Regenerate the shipped evaluation trajectories (seeded, so the files never change).

    python trajectories/make_trajectories.py      # rewrites trajectories/*.csv and manip/*.csv

Experiment II (human finger, 0..40 deg): step, slow, faster, fast.
Experiment I (two-link manipulator, -25..40 deg): ten files, see README.md.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from tracker_lite.task import generate as g
from tracker_lite.task.trajectory import Trajectory, save_csv

HERE = Path(__file__).resolve().parent
SEED = 20240613
N = 250                                              # rows: 25 s at 100 ms


def _named(t: Trajectory, name: str, how: str) -> Trajectory:
    return Trajectory(name, t.t_s, t.angle_deg, t.velocity_dps, t.joints, t.source, False,
                      f"{name}: {how}\nmade by trajectories/make_trajectories.py (seed {SEED}): {t.source}")


def finger_suite(rng: np.random.Generator) -> list[Trajectory]:
    """The paper's experiment II set: a step trajectory and human-like motions at three speeds."""
    lo, hi = 0.0, 40.0
    return [
        _named(g.staircase(240, lo, hi, 6.0, 40, 5.0), "step", "angle increases in 6 deg steps every 4 s, 5 to 35 deg"),
        _named(g.human_like(rng, N, "slow", lo, hi), "slow", "human-like minimum-jerk moves, slow (3-4.5 s per move)"),
        _named(g.human_like(rng, N, "faster", lo, hi), "faster", "human-like moves, a little faster (1.1-1.6 s per move)"),
        _named(g.human_like(rng, N, "fast", lo, hi), "fast", "human-like moves, fast (0.6-0.9 s per move)"),
    ]


def manip_suite(rng: np.random.Generator) -> list[Trajectory]:
    """The paper's experiment I set of ten evaluation trajectories."""
    lo, hi = -25.0, 40.0
    rm = g.random_moves
    return [
        _named(rm(rng, N, -25, 40, 1.0, start_deg=7.5), "random_1deg", "random move U(-1, 1) deg every step, -25..40 deg"),
        _named(rm(rng, N, -10, 30, 2.0, start_deg=10.0), "random_2deg", "random move U(-2, 2) deg every step, -10..30 deg"),
        _named(rm(rng, N, -25, 40, 3.0, start_deg=7.5), "random_3deg", "random move U(-3, 3) deg every step, -25..40 deg"),
        _named(rm(rng, N, 0, 40, 5.0, start_deg=20.0), "random_5deg", "random move U(-5, 5) deg every step, 0..40 deg"),
        _named(g.constant_velocity(N, -20, 35, 25.0, start_deg=0.0), "const_25dps",
               "constant velocity +/-25 deg/s (2.5 deg per step) between -20 and 35 deg"),
        _named(g.constant_velocity(N, -20, 35, 100.0, start_deg=0.0), "const_100dps",
               "constant velocity +/-100 deg/s (10 deg per step, the paper's +/-10 deg) between -20 and 35 deg"),
        _named(g.staircase(N, lo, hi, -5.0, 20, 35.0), "step_minus5", "moves by -5 deg every 20 steps from 35 deg, reversing at the range ends"),
        _named(g.staircase(N, -25, 40, 13.0, 20, -25.0), "step_13", "moves by +/-13 deg every 20 steps between -25 and 40 deg"),
        _named(g.sine(N, 7.5, 30.0, 10.0), "sine_slow", "7.5 + 30 sin(2 pi t / 10 s) deg"),
        _named(g.sine(N, 7.5, 30.0, 4.0), "sine_fast", "7.5 + 30 sin(2 pi t / 4 s) deg"),
    ]


def main(out_dir: Path = HERE) -> None:
    rng = np.random.default_rng(SEED)
    for t in finger_suite(rng):
        save_csv(t, out_dir / f"{t.name}.csv")
    for i, t in enumerate(manip_suite(rng)):
        save_csv(t, out_dir / "manip" / f"{i:02d}_{t.name}.csv")


if __name__ == "__main__":
    main()
