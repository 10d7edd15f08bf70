"""Can this machine's learner hold the recipe's update ratio at the control rate? Measured at start-up.

The real-time runtime trains at most `train.train_ratio` updates per environment step. At a control
period P (and a simulator speed-up s) that asks for train_ratio * s / P updates per second; a learner
whose update takes U seconds manages 1 / U. When it cannot, the run still goes on, and
`train.ratio_floor` decides how: above 0 the collector holds (vented) between episodes until the
learner catches up, so the person in the glove waits; at 0 it never waits and the run trains on
fewer updates per step than the recipe's.

The Pi budget (`tracker-lite bench`, docs/raspberry-pi.md) scales an update time measured on the
project's x86 development core by PI_CORE_SPEED: the same single-threaded NumPy update takes about
7x as long on a Pi 4 core and 4x on a Pi 5 core (published single-core ratios, not a Pi measurement).
"""
from __future__ import annotations

import copy
import platform
import time

import numpy as np

from ..config import Config


def synthetic_batch(cfg: Config, d, seed: int = 0) -> dict:
    """A replay batch (B, T, ...) in raw units of the agent's sizes `d`, for timing only."""
    B, T = cfg.train.batch, cfg.train.seq_len
    rng = np.random.default_rng(seed)
    n = (d.obs - d.act) // 2                      # joints: [angle (n), velocity (n), pressure (m)]
    scale = [20.0] * n + [100.0] * (d.obs - d.act - n) + [80.0] * d.act
    offset = [0.0] * (d.obs - d.act) + [150.0] * d.act
    return {"obs": (rng.normal(size=(B, T, d.obs)) * scale + offset).astype(np.float32),
            "action": rng.uniform(-1, 1, (B, T, d.act)).astype(np.float32),
            "reward": (-rng.random((B, T)) * 0.1).astype(np.float32),
            "target": np.zeros((B, T, 2), np.float32),
            "tau": (rng.normal(size=(B, T, d.tau)) * 20).astype(np.float32),
            "tau_prev": (rng.normal(size=(B, T, d.tau)) * 20).astype(np.float32),
            "is_first": np.zeros((B, T), bool), "is_last": np.zeros((B, T), bool)}


def measure_update_s(agent, updates: int = 3) -> float:
    """Median seconds of one full update (world model + actor-critic) on a copy of `agent`, after a warm-up.

    The copy trains on a synthetic batch, so the agent itself (weights, optimiser, update count,
    random stream) is untouched.
    """
    twin = copy.deepcopy(agent)
    batch = synthetic_batch(twin.cfg, twin.d)
    twin.train(batch)                             # first-call costs: page faults, the tau bank's first draw
    times = []
    for _ in range(max(1, updates)):
        t0 = time.perf_counter()
        twin.train(batch)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def ratio_note(update_s: float, cfg: Config, speed: float = 1.0) -> str | None:
    """The start-up warning when an update of `update_s` seconds cannot hold train.train_ratio; else None."""
    tc = cfg.train
    steps_per_s = speed / cfg.env.control_period_s
    needed = tc.train_ratio * steps_per_s                                  # updates per second asked for
    if update_s <= 0 or needed <= 0 or 1.0 / update_s >= needed:
        return None
    held = 1.0 / (update_s * steps_per_s)                                  # updates per env step managed
    head = (f"warning: one learner update takes {1e3 * update_s:.0f} ms here (measured at start-up), so at "
            f"{steps_per_s:g} control steps/s the learner holds about {held:.2f} updates per step, below "
            f"train.train_ratio {tc.train_ratio:g}")
    if tc.ratio_floor <= 0:
        return (head + "; train.ratio_floor is 0, so the collector never waits and the run trains on fewer "
                "updates per step than the recipe's (set train.ratio_floor to make it wait instead)")
    if held >= tc.ratio_floor:
        return head + f"; that is above train.ratio_floor {tc.ratio_floor:g}, so the collector will not wait"
    return (head + f"; below train.ratio_floor {tc.ratio_floor:g} the collector holds (vented) between episodes "
            f"until the learner catches up, so collection runs at about {100 * held / tc.ratio_floor:.0f} % of "
            f"real time")


PI_CORE_SPEED = {"Pi 4": 1 / 7, "Pi 5": 1 / 4}   # a Pi core's speed against the x86 development core


def updates_per_step(update_s: float, cfg: Config) -> float:
    """Learner updates one core sustains per control step at the config's control period."""
    return cfg.env.control_period_s / update_s if update_s > 0 else float("inf")


def pi_budget(update_s: float, cfg: Config, machine: str | None = None) -> list[dict]:
    """Rows {core, update_ms, updates_per_step, train_ratio, met, wall_factor} for this machine and each Pi.

    The Pi rows scale this machine's time by PI_CORE_SPEED, so they assume this is the x86 development
    core; on an ARM machine (a Pi itself) only its own row is given. wall_factor: how much longer than
    train.steps of real time a training takes when train.ratio_floor makes the collector wait for the
    learner at the recipe's ratio (train.ratio_floor = train.train_ratio; 1 when the core keeps up).
    """
    machine = platform.machine() if machine is None else machine
    cores = [(f"this machine ({machine})", 1.0)]
    if machine.lower() not in ("aarch64", "arm64", "armv7l"):
        cores += [(f"{name} core (scaled x{1 / c:g})", c) for name, c in PI_CORE_SPEED.items()]
    ratio, rows = cfg.train.train_ratio, []
    for name, speed in cores:
        u = update_s / speed
        held = updates_per_step(u, cfg)
        rows.append({"core": name, "update_ms": 1e3 * u, "updates_per_step": held, "train_ratio": ratio,
                     "met": held >= ratio, "wall_factor": max(1.0, ratio / held) if held > 0 else float("inf")})
    return rows
