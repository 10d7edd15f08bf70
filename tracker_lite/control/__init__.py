"""Fixed controllers: anything with `reset()` and `act(obs, tau_raw) -> action_kpa (m,)`.

The PID and its gains files live here; the registry of every controller by name (PID and the
learned policy) is `tracker_lite.run.controllers`, above the driver that steps them.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Protocol

import numpy as np

from .pid import PIDController, PIDGains
from ..resources import pid_gains_file

GAINS_FILE = "pid_gains.json"            # name of the gains file inside a run directory


class Controller(Protocol):
    def reset(self) -> None: ...
    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray: ...


def shipped_gains_path(cfg) -> Path:
    """The default gains file shipped for the config's simulator preset (made by tune-pid)."""
    return pid_gains_file(cfg.env.preset)


def load_gains(path, key: str = "gains") -> PIDGains:
    """Read a gains JSON written by `tracker-lite tune-pid` ({"gains": {...}, ...} or the bare dict)."""
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
        if key not in d and key != "gains":
            raise ValueError(f"no {key!r} entry")
        return PIDGains.from_dict(d.get(key, d))
    except (OSError, json.JSONDecodeError, ValueError, TypeError, AttributeError) as e:
        raise ValueError(f"{path}: not a valid PID gains file ({e}); re-run tracker-lite tune-pid") from e


def find_gains(cfg, run_dir=None, key: str = "gains") -> tuple[PIDGains, str]:
    """Gains from run_dir/pid_gains.json, else the shipped file for the preset, else defaults; and where from.

    key="zn_gains" picks the plain Ziegler-Nichols gains (before refinement) from the same file.
    """
    candidates = []
    if run_dir is not None:
        candidates.append(Path(run_dir) / GAINS_FILE)
    candidates.append(shipped_gains_path(cfg))
    for c in candidates:
        if c.is_file():
            return load_gains(c, key), str(c)
    return PIDGains(), "built-in defaults"


def _env_dims(cfg, env) -> tuple[int, int, object, float]:
    if env is None:
        return 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s
    p_lim = np.minimum(np.asarray(env.p_limit_kpa, np.float64), cfg.env.p_limit_kpa)
    return int(env.n_joints), int(env.n_muscles), p_lim, float(env.period_s)


def build_pid(cfg, run_dir=None, env=None, key: str = "gains") -> PIDController:
    """A PID sized for `env` (or the config) with gains from `find_gains`; key="zn_gains": the plain ZN gains."""
    gains, _ = find_gains(cfg, run_dir, key)
    n, m, p_lim, dt = _env_dims(cfg, env)
    return PIDController(gains, n, m, p_lim, dt)


__all__ = ["Controller", "PIDController", "PIDGains", "build_pid", "find_gains", "load_gains", "shipped_gains_path"]
