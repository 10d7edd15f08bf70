"""Seeded target-trajectory generators: the paper's training sets and the evaluation shapes.

Everything takes a `numpy.random.Generator`, so one seed gives one set. Angles are in degrees
on the 100 ms grid; every generator keeps its output inside [lo, hi].
"""
from __future__ import annotations

import numpy as np

from .trajectory import PERIOD_S, Trajectory, from_angles

# Human-like speeds: (movement duration range in s, hold duration range in s) per speed name.
# A minimum-jerk move of amplitude A over D seconds peaks at 1.875 A / D deg/s.
HUMAN_SPEEDS: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "slow": ((3.0, 4.5), (0.5, 1.5)),
    "medium": ((1.8, 2.6), (0.4, 1.0)),
    "faster": ((1.1, 1.6), (0.3, 0.8)),
    "fast": ((0.6, 0.9), (0.2, 0.5)),
}


def _check_range(lo: float, hi: float, n_steps: int) -> None:
    if not hi > lo:
        raise ValueError(f"angle range needs hi > lo, got [{lo}, {hi}]")
    if n_steps < 2:
        raise ValueError(f"n_steps must be >= 2, got {n_steps}")


def random_moves(rng: np.random.Generator, n_steps: int, lo: float, hi: float, max_step_deg: float = 3.0,
                 start_deg: float | None = None, name: str = "random_moves") -> Trajectory:
    """The paper's training targets: every step the target moves by U(-max_step, max_step) deg, reflected into [lo, hi]."""
    _check_range(lo, hi, n_steps)
    a = np.empty(n_steps)
    a[0] = rng.uniform(lo, hi) if start_deg is None else float(np.clip(start_deg, lo, hi))
    steps = rng.uniform(-max_step_deg, max_step_deg, size=n_steps - 1)
    for t in range(1, n_steps):
        x = a[t - 1] + steps[t - 1]
        if x > hi:                                   # reflect at the range ends
            x = 2 * hi - x
        elif x < lo:
            x = 2 * lo - x
        a[t] = float(np.clip(x, lo, hi))
    return from_angles(name, a, source=f"random_moves(max_step_deg={max_step_deg:g}, range=[{lo:g}, {hi:g}])")


def _min_jerk(a0: float, a1: float, n: int) -> np.ndarray:
    """n samples (excluding the start) of a minimum-jerk move from a0 to a1."""
    s = np.arange(1, n + 1) / n
    return a0 + (a1 - a0) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)


def human_like(rng: np.random.Generator, n_steps: int, speed: str, lo: float, hi: float,
               margin_deg: float = 2.0, name: str | None = None) -> Trajectory:
    """Smooth human-like motion: minimum-jerk moves between random angles with pauses, at a named speed."""
    _check_range(lo, hi, n_steps)
    if speed not in HUMAN_SPEEDS:
        raise ValueError(f"unknown speed {speed!r}: choose from {', '.join(HUMAN_SPEEDS)}")
    (d_lo, d_hi), (h_lo, h_hi) = HUMAN_SPEEDS[speed]
    a_lo, a_hi = lo + margin_deg, hi - margin_deg
    span = a_hi - a_lo
    out = [rng.uniform(a_lo, a_hi)]
    while len(out) < n_steps:
        cur = out[-1]
        # next via-point at least a quarter of the range away, so every move is a real motion
        for _ in range(20):
            nxt = rng.uniform(a_lo, a_hi)
            if abs(nxt - cur) >= 0.25 * span:
                break
        n_move = max(2, int(round(rng.uniform(d_lo, d_hi) / PERIOD_S)))
        n_hold = int(round(rng.uniform(h_lo, h_hi) / PERIOD_S))
        out.extend(_min_jerk(cur, nxt, n_move))
        out.extend([nxt] * n_hold)
    a = np.clip(np.array(out[:n_steps]), lo, hi)
    return from_angles(name or f"human_{speed}", a, source=f"human_like(speed={speed}, range=[{lo:g}, {hi:g}])")


def constant_velocity(n_steps: int, lo: float, hi: float, speed_dps: float, start_deg: float | None = None,
                      name: str = "constant_velocity") -> Trajectory:
    """Triangle wave: the target moves at +/- speed_dps between lo and hi, turning at the ends."""
    _check_range(lo, hi, n_steps)
    span = hi - lo
    x0 = (lo if start_deg is None else start_deg) - lo
    s = x0 + speed_dps * PERIOD_S * np.arange(n_steps)                       # unfolded distance
    phase = np.mod(s, 2 * span)
    a = lo + np.where(phase <= span, phase, 2 * span - phase)
    return from_angles(name, a, source=f"constant_velocity(speed_dps={speed_dps:g}, range=[{lo:g}, {hi:g}])")


def staircase(n_steps: int, lo: float, hi: float, step_deg: float, every: int, start_deg: float,
              name: str = "staircase") -> Trajectory:
    """Move by step_deg every `every` steps, reversing direction when the next level would leave [lo, hi]."""
    _check_range(lo, hi, n_steps)
    a = np.empty(n_steps)
    level, d = float(start_deg), float(step_deg)
    for t in range(n_steps):
        if t > 0 and t % every == 0:
            if not lo <= level + d <= hi:
                d = -d
            level = float(np.clip(level + d, lo, hi))
        a[t] = level
    return from_angles(name, a, source=f"staircase(step_deg={step_deg:g}, every={every}, start={start_deg:g})")


def random_steps(rng: np.random.Generator, n_steps: int, lo: float, hi: float, min_step_deg: float,
                 max_step_deg: float, min_every: int = 15, max_every: int = 30, name: str = "random_steps") -> Trajectory:
    """Steps of random sizes in [min_step_deg, max_step_deg] and random sign, held 15-30 periods, inside [lo, hi]."""
    _check_range(lo, hi, n_steps)
    if not 0 < min_step_deg <= max_step_deg:
        raise ValueError(f"random_steps: need 0 < min_step_deg <= max_step_deg, got {min_step_deg}, {max_step_deg}")
    a = np.empty(n_steps)
    level, t = 0.5 * (lo + hi), 0
    while t < n_steps:
        hold = int(rng.integers(min_every, max_every + 1))
        a[t:t + hold] = level
        t += hold
        d = float(rng.uniform(min_step_deg, max_step_deg)) * (1.0 if rng.random() < 0.5 else -1.0)
        level = level + d if lo <= level + d <= hi else level - d
        level = float(np.clip(level, lo, hi))
    return from_angles(name, a, source=f"random_steps({min_step_deg:g}..{max_step_deg:g} deg)")


def sine(n_steps: int, center_deg: float, amplitude_deg: float, period_s: float, name: str = "sine") -> Trajectory:
    """center + amplitude * sin(2 pi t / period)."""
    t = np.arange(n_steps) * PERIOD_S
    a = center_deg + amplitude_deg * np.sin(2 * np.pi * t / period_s)
    vel = amplitude_deg * 2 * np.pi / period_s * np.cos(2 * np.pi * t / period_s)
    return from_angles(name, a, velocity_dps=vel,
                       source=f"sine(center={center_deg:g}, amplitude={amplitude_deg:g}, period_s={period_s:g})")


def training_set(rng: np.random.Generator, kind: str, count: int, n_steps: int, lo: float, hi: float) -> list[Trajectory]:
    """`count` training targets: "manip" = random moves (step size drawn per trajectory, as the paper
    trains), "finger" = human-like motions cycling through the four speeds, "kinds" = random moves, steps,
    triangles and sines in turn (the residual controller's on the manipulator: task/suites.py, training_kind)."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if kind == "manip":
        return [random_moves(rng, n_steps, lo, hi, max_step_deg=float(rng.uniform(0.5, 5.0)), name=f"train_{i:03d}")
                for i in range(count)]
    if kind == "finger":
        speeds = list(HUMAN_SPEEDS)
        return [human_like(rng, n_steps, speeds[i % len(speeds)], lo, hi, name=f"train_{i:03d}") for i in range(count)]
    if kind == "kinds":
        return [_of_kind(rng, i % 4, n_steps, lo, hi, f"train_{i:03d}") for i in range(count)]
    raise ValueError(f"unknown training-set kind {kind!r}: choose 'manip', 'finger' or 'kinds'")


def _of_kind(rng: np.random.Generator, k: int, n_steps: int, lo: float, hi: float, name: str) -> Trajectory:
    """The "kinds" set's k-th kind, its size and speed drawn: random moves, steps, triangles, sines."""
    span = hi - lo
    if k == 0:
        return random_moves(rng, n_steps, lo, hi, max_step_deg=float(rng.uniform(0.5, 5.0)), name=name)
    if k == 1:
        return random_steps(rng, n_steps, lo, hi, 0.03 * span, 0.25 * span, name=name)
    if k == 2:
        return constant_velocity(n_steps, lo + 0.1 * span, hi - 0.1 * span, float(rng.uniform(5.0, 100.0)),
                                 start_deg=float(rng.uniform(lo + 0.1 * span, hi - 0.1 * span)), name=name)
    amp = float(rng.uniform(0.05, 0.35)) * span
    return sine(n_steps, float(rng.uniform(lo + amp, hi - amp)), amp, float(rng.uniform(0.8, 5.0)), name=name)
