"""Every controller by name: `build_controller(name, cfg, run_dir, env)`.

    pid      the tuned PID (Ziegler-Nichols + refinement; gains from the run, else the shipped file)
    pid-zn   the plain Ziegler-Nichols gains of the same tuning (the paper's baseline)
    policy       the learned policy of a run (its snapshot.npz; the latest run under runs/ by default),
                 whichever kind it was trained as
    tracker      the same, insisting on the paper's Tracker (the actor's action is the command)
    tracker+pid  the same, insisting on the residual controller (the run's PID plus the actor's residual)

A controller has `reset()` and `act(obs, tau_raw) -> pressures (kPa)`; the driver steps them all.
"""
from __future__ import annotations

import json
from functools import partial
from pathlib import Path
from typing import Callable

from ..control import GAINS_FILE, Controller, build_pid, find_gains
from ..control.pid import PIDLaw
from ..files import atomic_write_json
from .policy import build_policy

CONTROLLERS: dict[str, Callable[..., Controller]] = {
    "pid": build_pid,
    "pid-zn": partial(build_pid, key="zn_gains"),
    "policy": build_policy,
    "tracker": partial(build_policy, kind="tracker"),
    "tracker+pid": partial(build_policy, kind="tracker+pid"),
}
FIXED = frozenset({"pid", "pid-zn"})    # every other controller is learned: it loads a run's snapshot


def is_learned(name: str) -> bool:
    """True for a controller that acts with a trained run's snapshot (chosen by policy.policy_run_for)."""
    return name in CONTROLLERS and name not in FIXED


def residual_base(cfg, run_dir, n_joints: int = 1, n_muscles: int = 2, log=None) -> PIDLaw | None:
    """The PID a tracker+pid run learns its residual on (None for the paper's Tracker).

    Its gains are the run's own pid_gains.json; a new run gets a copy of the gains `find_gains` picks
    (the preset's shipped file unless the caller put a user's or a tuned file there first), so that
    resuming, playing and evaluating the run use the gains it was trained on.
    """
    if cfg.ac.controller != "tracker+pid":
        return None
    own = Path(run_dir) / GAINS_FILE
    gains, source = find_gains(cfg, run_dir)
    if not own.is_file():
        rec = json.loads(Path(source).read_text(encoding="utf-8")) if Path(source).is_file() else {"gains": gains.to_dict()}
        atomic_write_json(own, dict(rec, copied_from=source))
        if log is not None:
            log(f"tracker+pid: the residual's base is the PID of {source} (copied to {own})")
    return PIDLaw.make(gains, n_joints, n_muscles, cfg.env.p_limit_kpa, cfg.env.control_period_s)


def build_controller(name: str, cfg, run_dir=None, env=None) -> Controller:
    """A controller by registry name, sized for `env` (or the config if env is None)."""
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}: choose from {', '.join(sorted(CONTROLLERS))}")
    return CONTROLLERS[name](cfg, run_dir=run_dir, env=env)
