"""Controllers: anything with `reset()` and `act(obs, tau_raw) -> action_kpa (m,)`.

`build_controller(name, cfg, run_dir, env)` looks the name up in `CONTROLLERS`, a registry of
factories `(cfg, run_dir, env) -> Controller`; other parts add theirs (e.g. "policy").
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from .pid import PIDController, PIDGains

GAINS_FILE = "pid_gains.json"            # name of the gains file inside a run directory


class Controller(Protocol):
    def reset(self) -> None: ...
    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray: ...


def shipped_gains_path(cfg) -> Path:
    """The default gains file shipped for the config's simulator preset (made by tune-pid)."""
    from ..resources import pid_gains_file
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


def _build_pid(cfg, run_dir=None, env=None, key: str = "gains") -> PIDController:
    gains, _ = find_gains(cfg, run_dir, key)
    n, m, p_lim, dt = _env_dims(cfg, env)
    return PIDController(gains, n, m, p_lim, dt)


def _build_pid_zn(cfg, run_dir=None, env=None) -> PIDController:
    return _build_pid(cfg, run_dir, env, key="zn_gains")


# "pid": tuned gains (ZN + refinement); "pid-zn": the plain Ziegler-Nichols gains of the same tuning.
CONTROLLERS: dict[str, Callable[..., Controller]] = {"pid": _build_pid, "pid-zn": _build_pid_zn}


# Controllers registered by modules outside control/: imported on first use of the name.
_PLUGINS = {"policy": "tracker_lite.run.policy"}


def build_controller(name: str, cfg, run_dir=None, env=None) -> Controller:
    """A controller by registry name ("pid", ...), sized for `env` (or the config if env is None)."""
    if name not in CONTROLLERS and name in _PLUGINS:
        import importlib
        importlib.import_module(_PLUGINS[name])
    if name not in CONTROLLERS:
        raise ValueError(f"unknown controller {name!r}: choose from {', '.join(sorted(CONTROLLERS))}")
    return CONTROLLERS[name](cfg, run_dir=run_dir, env=env)


__all__ = ["CONTROLLERS", "Controller", "PIDController", "PIDGains", "build_controller", "find_gains", "load_gains"]
