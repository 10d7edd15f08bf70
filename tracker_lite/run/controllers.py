"""Every controller by name: `build_controller(name, cfg, run_dir, env)`.

    pid      the tuned PID (Ziegler-Nichols + refinement; gains from the run, else the shipped file)
    pid-zn   the plain Ziegler-Nichols gains of the same tuning (the paper's baseline)
    policy   the learned policy of a run (its snapshot.npz; the latest run under runs/ by default)

A controller has `reset()` and `act(obs, tau_raw) -> pressures (kPa)`; the driver steps them all.
"""
from __future__ import annotations

from functools import partial
from typing import Callable

from ..control import Controller, build_pid
from .policy import build_policy

CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "pid": build_pid,
    "pid-zn": partial(build_pid, key="zn_gains"),
    "policy": build_policy,
}
FIXED = frozenset({"pid", "pid-zn"})    # every other controller is learned: it loads a run's snapshot


def is_learned(name: str) -> bool:
    """True for a controller that acts with a trained run's snapshot (chosen by policy.policy_run_for)."""
    return name in CONTROLLERS and name not in FIXED


def build_controller(name: str, cfg, run_dir=None, env=None) -> Controller:
    """A controller by registry name, sized for `env` (or the config if env is None)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}: choose from {', '.join(sorted(CONTROLLERS))}")
    return CONTROLLERS[name](cfg, run_dir=run_dir, env=env)
