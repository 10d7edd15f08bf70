"""The finger plant fitted to a rig's logged episodes, and the offline gain search on the fitted simulator.

A rig's tuning logs segments (one reset to the next): the angle read at the reset and after every step, and the
pressures the supervisor applied at every step (`tune_rig.RigClock`). `fit_plant` looks for the simulated
participant whose noise-free simulator, started at rest at each segment's first reading and driven open loop by
the same applied pressures, reads the angles closest to the logged ones: the mean squared error over all steps
(deg^2) is what it minimises. Open loop because the plant is stable (a spring): its angle is a function of the
pressure history, and a closed-loop replay would let the feedback hide a wrong gain.

What is fitted is the finger preset's participant layer (`envs.params.draw_participant`, `draw_friction`) within
its documented ranges, the parameters a PID's gains depend on:

| name        | range              | what it sets                                                   |
|-------------|--------------------|----------------------------------------------------------------|
| size        | 0.85-1.15          | moment arms (the plant's gain) and inertia                     |
| k_j         | 0.025-0.05 N m/rad | passive stiffness (log scale)                                  |
| theta_r     | 5-35 deg           | passive rest angle (where the feedforward is centred)          |
| zeta        | 0.8-2.0            | damping ratio of the passive joint (log)                       |
| band_deg    | 0.5-15 deg         | the vented rest band: joint stiction (log)                     |
| fric_per_pa | 1e-8-4e-8 N m/Pa   | the break-away's growth with muscle pressure (log)             |
| latency_s   | 0.02-0.08 s        | the glove's lag                                                |
| eta_f/eta_e | 0.85-1.15          | flexor / extensor strength (the unit spread)                   |
| h           | 0.85-1.15          | braid hysteresis of both muscles (the unit spread)             |

The search is Nelder-Mead on the unit cube (each parameter mapped linearly or logarithmically onto its range,
every point clipped into the cube), started from the best of a few seeded space-filling points and restarted
once from its best with a smaller simplex; about 0.3 ms of simulation per logged step, no scipy.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Callable

import numpy as np

from ..envs.finger_env import FingerEnv
from ..envs.params import FRICTION_RANGES, HUMAN_RANGES, RAD, UNIT_SPREAD, apply_participant, preset_params
from ..envs.sim import safe_dt
from .tune import Rollout, tune_pid

FIT_PARAMS = (      # (name, low, high, log scale)
    ("size", *HUMAN_RANGES["size"], False),
    ("k_j", *HUMAN_RANGES["k_j"], True),
    ("theta_r", *HUMAN_RANGES["theta_r"], False),
    ("zeta", *HUMAN_RANGES["zeta"], True),
    ("band_deg", *FRICTION_RANGES["band_deg"], True),
    ("fric_per_pa", *FRICTION_RANGES["fric_per_pa"], True),
    ("latency_s", *FRICTION_RANGES["latency_s"], False),
    ("eta_f", *UNIT_SPREAD, False),
    ("eta_e", *UNIT_SPREAD, False),
    ("h", *UNIT_SPREAD, False),
)
FIT_EVALS = 200             # simulations of the logged segments a fit may spend (about 1 min at 800 steps)
FIT_STEPS = 800             # logged steps a fit replays at most (the experiments first, then episodes spread)
SCREEN_POINTS = 8           # seeded space-filling starts before the simplex


def to_values(x: np.ndarray, names: tuple[str, ...]) -> dict[str, float]:
    """Unit-cube coordinates (d,) of the free parameters `names` -> their physical values."""
    spec = {p[0]: p[1:] for p in FIT_PARAMS}
    out = {}
    for xi, name in zip(np.clip(x, 0.0, 1.0), names):
        lo, hi, log = spec[name]
        out[name] = float(math.exp(math.log(lo) + xi * (math.log(hi) - math.log(lo))) if log else lo + xi * (hi - lo))
    return out


def to_unit(values: dict[str, float], names: tuple[str, ...]) -> np.ndarray:
    """The inverse of `to_values` (clipped to the cube)."""
    spec = {p[0]: p[1:] for p in FIT_PARAMS}
    x = []
    for name in names:
        lo, hi, log = spec[name]
        v = values[name]
        x.append((math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if log else (v - lo) / (hi - lo))
    return np.clip(np.array(x), 0.0, 1.0)


def centre() -> dict[str, float]:
    """The middle of every range (on its own scale): the fit's prior guess and the value of parameters held fixed."""
    names = tuple(p[0] for p in FIT_PARAMS)
    return to_values(np.full(len(names), 0.5), names)


def plant_params(values: dict[str, float], period_s: float = 0.1):
    """Finger simulator parameters (SimParams) of a participant with these values; (params, the participant draw)."""
    v = dict(centre(), **values)
    draw = dict(size=v["size"], k_j=v["k_j"], theta_r=v["theta_r"], zeta=v["zeta"], limit_shift=0.0,
                tremor_sigma=0.0, units=((v["eta_f"], 1.0, v["h"]), (v["eta_e"], 1.0, v["h"])),
                band_deg=v["band_deg"], fric_per_pa=v["fric_per_pa"], latency_s=v["latency_s"])
    p = replace(apply_participant(preset_params("finger"), draw), participant="fitted")
    return replace(p, dt=safe_dt(p, period_s)), draw


def simulate(params, segment: dict, period_s: float) -> np.ndarray:
    """Noise-free readings (T,) after each applied pressure of `segment` ({"y": (T+1,), "u": (T, m)}), from rest
    at its first reading."""
    env = FingerEnv(params, p_limit_kpa=params.p_max / 1e3, period_s=period_s, sensor_noise=False, check=False)
    env.reset(options={"theta0_deg": float(segment["y"][0])})
    return np.array([env.step(u)[0][0] for u in np.asarray(segment["u"], np.float64)])


def fit_cost(values: dict[str, float], segments: list[dict], period_s: float) -> float:
    """Mean squared reading error (deg^2) of the simulated participant over every logged step of `segments`."""
    params, _ = plant_params(values, period_s)
    err, n = 0.0, 0
    for s in segments:
        y = np.asarray(s["y"], np.float64)[1:]
        e = simulate(params, s, period_s) - y
        err, n = err + float(np.sum(e * e)), n + len(e)
    c = err / max(n, 1)
    return c if np.isfinite(c) else 1e9


def nelder_mead(f: Callable[[np.ndarray], float], x0: np.ndarray, step: float, max_evals: int,
                x_tol: float = 2e-3) -> tuple[np.ndarray, float, int]:
    """Minimise f over the unit cube from x0 (d,): reflection 1, expansion 2, contraction 1/2, shrink 1/2, every
    point clipped into the cube. Stops after `max_evals` evaluations or when the simplex is smaller than `x_tol`."""
    d = len(x0)
    X = [np.clip(x0, 0, 1)]
    for i in range(d):                    # a simplex of `step` along each axis, inward at a bound
        e = np.zeros(d)
        e[i] = step if x0[i] + step <= 1.0 else -step
        X.append(np.clip(x0 + e, 0, 1))
    F = [f(x) for x in X]
    evals = len(F)
    while evals < max_evals:
        order = np.argsort(F)
        X, F = [X[i] for i in order], [F[i] for i in order]
        if max(float(np.max(np.abs(x - X[0]))) for x in X[1:]) < x_tol:
            break
        c = np.mean(X[:-1], axis=0)
        xr = np.clip(c + (c - X[-1]), 0, 1)
        fr = f(xr)
        evals += 1
        if fr < F[0] and evals < max_evals:
            xe = np.clip(c + 2.0 * (c - X[-1]), 0, 1)
            fe = f(xe)
            evals += 1
            X[-1], F[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < F[-2]:
            X[-1], F[-1] = xr, fr
        else:
            xc = np.clip(c + 0.5 * ((xr if fr < F[-1] else X[-1]) - c), 0, 1)
            fc = f(xc)
            evals += 1
            if fc < min(fr, F[-1]):
                X[-1], F[-1] = xc, fc
            else:                         # shrink towards the best
                for i in range(1, d + 1):
                    if evals >= max_evals:
                        break
                    X[i] = X[0] + 0.5 * (X[i] - X[0])
                    F[i] = f(X[i])
                    evals += 1
    k = int(np.argmin(F))
    return X[k], float(F[k]), evals


def pick_segments(segments: list[dict], max_steps: int = FIT_STEPS) -> list[dict]:
    """The segments a fit replays: every experiment (holds, relay or step tests) first, then closed-loop episodes
    spread over the search (the first and the last included) while `max_steps` allows."""
    exp = [s for s in segments if s.get("phase") != "search" and len(s["u"]) > 0]
    eps = [s for s in segments if s.get("phase") == "search" and len(s["u"]) > 0]
    out, steps = [], 0
    for s in exp:
        if steps + len(s["u"]) <= max_steps:
            out.append(s)
            steps += len(s["u"])
    if eps:
        n_left = max(0, (max_steps - steps) // max(len(eps[0]["u"]), 1))
        idx = np.unique(np.round(np.linspace(0, len(eps) - 1, min(n_left, len(eps)))).astype(int)) if n_left else []
        out += [eps[i] for i in idx]
    return out


def fit_plant(segments: list[dict], period_s: float, max_evals: int = FIT_EVALS,
              free: tuple[str, ...] | None = None, fixed: dict[str, float] | None = None, seed: int = 0,
              log: Callable[[str], None] = lambda s: None) -> dict:
    """Fit the parameters `free` (default all of FIT_PARAMS; the others at `fixed` or the centre of their range)
    to `segments`; returns {"values", "mse_deg2", "start_mse_deg2", "evaluations", "steps", "seconds"}."""
    t0 = time.monotonic()
    names = tuple(p[0] for p in FIT_PARAMS) if free is None else tuple(free)
    base = dict(centre(), **(fixed or {}))
    cost = lambda x: fit_cost(dict(base, **to_values(x, names)), segments, period_s)   # noqa: E731
    rng = np.random.default_rng(seed)
    d = len(names)
    n_screen = min(SCREEN_POINTS, max(0, max_evals // 4))
    lhs = (np.argsort(rng.random((d, n_screen)), axis=1).T + rng.random((n_screen, d))) / max(n_screen, 1)
    starts = [np.full(d, 0.5)] + list(lhs)                       # the centre, then a Latin hypercube
    scores = [cost(x) for x in starts]
    evals = len(starts)
    start_mse = scores[0]
    x, fx = starts[int(np.argmin(scores))], float(np.min(scores))
    for step in (0.25, 0.08):                                    # one restart from the best, smaller
        if evals >= max_evals - d - 1:
            break
        x1, f1, n = nelder_mead(cost, x, step, max_evals - evals)
        evals += n
        if f1 < fx:
            x, fx = x1, f1
    values = dict(base, **to_values(x, names))
    steps = sum(len(s["u"]) for s in segments)
    log(f"plant fit: reading MSE {start_mse:.2f} -> {fx:.2f} deg^2 over {steps} logged steps in {evals} simulations "
        f"({time.monotonic() - t0:.0f} s): " + ", ".join(f"{k} {_fmt(k, values[k])}" for k in names))
    return {"values": values, "free": list(names), "mse_deg2": fx, "start_mse_deg2": start_mse, "evaluations": evals,
            "segments": len(segments), "steps": steps, "seconds": round(time.monotonic() - t0, 1)}


def _fmt(name: str, v: float) -> str:
    return f"{v / RAD:.1f} deg" if name == "theta_r" else f"{v:.3g}"


def fitted_env_factory(values: dict[str, float], p_limit_kpa: float, period_s: float = 0.1, seed: int = 0):
    """A function that makes the fitted participant's simulator env, with its sensor noise, as `tune_pid` wants."""
    params, draw = plant_params(values, period_s)

    def make() -> FingerEnv:
        env = FingerEnv(params, p_limit_kpa=min(p_limit_kpa, params.p_max / 1e3), period_s=period_s,
                        sensor_noise=True, seed=seed, participant_draw=draw)
        env.reset()
        return env
    return make


def search_fitted(cfg, values: dict[str, float], rollout: Rollout, p_limit_kpa: float, period_s: float,
                  max_evals: int = 400, log: Callable[[str], None] = lambda s: None) -> dict:
    """The offline tune (`tune_pid`: feedforward, Ziegler-Nichols sweep, search on the tuning set) on the fitted
    participant, bounded by `max_evals` evaluations only (no wall clock): its record."""
    return tune_pid(cfg, fitted_env_factory(values, p_limit_kpa, period_s), rollout, budget_s=float("inf"),
                    log=log, max_evals=max_evals)
