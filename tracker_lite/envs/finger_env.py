"""Gymnasium-style env over the McKibben finger simulator (no gymnasium dependency).

| observation (float64, 2n + m)  | unit  | meaning                                                     |
|--------------------------------|-------|-------------------------------------------------------------|
| angle (n)                      | deg   | sensor reading (encoder or IMU glove) at the period's end   |
| velocity (n)                   | deg/s | finite difference of successive *measured* angles / period  |
| pressure (m)                   | kPa   | pressure-sensor readings, flexor first                      |

| action (m)                     | unit  | meaning                                                     |
|--------------------------------|-------|-------------------------------------------------------------|
| commanded gauge pressure       | kPa   | held for one period (zero-order hold); clipped to           |
|                                |       | [0, p_limit], NaN -> 0, then quantised by the 8-bit DAC     |

`step` returns reward 0.0, terminated False and truncated False: the physics env has no task
(a tracking wrapper adds the paper's reward, a time-limit wrapper truncates). `info` carries
the true state: true_angle_deg (n,), true_velocity_dps (n,), true_pressure_kpa (m,), t_s.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from ..config import EnvConfig
from .params import (RAD, MountDraw, SimParams, apply_mount, draw_mount, participant_params,
                     streams, to_dict)
from .sim import MuscleSim, Sensors, safe_dt
from .spaces import Box

JOINT_NAMES = ("mcp",)
MUSCLE_NAMES = ("flexor", "extensor")


class FingerEnv:
    """One finger joint with an antagonistic McKibben pair, stepped every `period_s`."""

    def __init__(self, params: SimParams, *, p_limit_kpa: float = 300.0, period_s: float = 0.1,
                 sensor_noise: bool = True, seed: int = 0, participant_draw: dict | None = None,
                 check: bool = True):
        if not 0.0 < p_limit_kpa <= params.p_max / 1e3:
            raise ValueError(f"p_limit_kpa = {p_limit_kpa} must be in (0, {params.p_max / 1e3:g}] kPa")
        if not period_s > 0.0:
            raise ValueError(f"period_s = {period_s} must be > 0")
        if not 0.0 <= params.sensor.latency_s < period_s:
            raise ValueError(f"sensor latency {params.sensor.latency_s} s must be shorter than the period")
        self.base_params = params              # before any re-attachment
        self.mount = MountDraw.zero()
        self.participant_draw = dict(participant_draw or {})
        self.p_limit_kpa = float(p_limit_kpa)
        self.period_s = float(period_s)
        self.sensor_noise = bool(sensor_noise)
        self._check = check
        self.n_joints, self.n_muscles = params.n_joints, params.n_muscles
        self._seed = int(seed)
        _, _, proc, sens = streams(self._seed)
        self.sim = MuscleSim(params, proc, check=check)
        self.sensors = Sensors(params, sens, sensor_noise)
        self.observation_space, self.action_space = self._spaces()
        self._last_angle = 0.0
        self._qu = params.p_fs / (2 ** params.dac_bits - 1)

    @property
    def params(self) -> SimParams:
        """The full parameter set in use (rig + participant + mount)."""
        return self.sim.params

    @property
    def angle_range_deg(self) -> tuple[float, float]:
        """The preset's task range (deg): manip (-25, 40), finger (0, 40)."""
        lo, hi = self.params.task_range_deg
        return float(lo), float(hi)

    def _spaces(self) -> tuple[Box, Box]:
        n, m = self.n_joints, self.n_muscles
        jn = JOINT_NAMES if n == len(JOINT_NAMES) else tuple(f"joint{i}" for i in range(n))
        mn = MUSCLE_NAMES if m == len(MUSCLE_NAMES) else tuple(f"muscle{i}" for i in range(m))
        pmax = self.params.p_max / 1e3
        obs = Box(low=np.array([-180.0] * n + [-5000.0] * n + [-50.0] * m),
                  high=np.array([180.0] * n + [5000.0] * n + [pmax + 50.0] * m),
                  names=tuple(f"{j}_angle" for j in jn) + tuple(f"{j}_velocity" for j in jn)
                  + tuple(f"{x}_pressure" for x in mn),
                  units=("deg",) * n + ("deg/s",) * n + ("kPa",) * m)
        act = Box(low=np.zeros(m), high=np.full(m, self.p_limit_kpa),
                  names=tuple(f"{x}_command" for x in mn), units=("kPa",) * m)
        return obs, act

    # ------------------------------------------------------------------------- gym API
    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        """Vent both muscles and settle at passive rest; `seed` re-seeds the noise streams.

        options: {"theta0_deg": x} starts at rest at angle x instead of the passive rest.
        """
        if seed is not None:
            self._seed = int(seed)
            _, _, proc, sens = streams(self._seed)
            self.sim.rng, self.sensors.rng = proc, sens
        options = dict(options or {})
        theta0 = options.pop("theta0_deg", None)
        if options:
            raise ValueError(f"unknown reset options {sorted(options)}: only 'theta0_deg' is known")
        self.sim.reset(None if theta0 is None else float(theta0) * RAD)
        self.sensors.reset()
        ang = self.sensors.angle_deg(self.sim.th, self.period_s)
        self._last_angle = ang
        obs = self._obs(ang, 0.0)
        info = self._info()
        info.update(params=to_dict(self.params), participant_draw=dict(self.participant_draw),
                    mount_draw=dict(vars(self.mount)), seed=self._seed)
        return obs, info

    def clean_action(self, action: Any) -> np.ndarray:
        """(m,) commanded kPa: NaN -> 0, clipped to [0, p_limit]."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (self.n_muscles,):
            raise ValueError(f"action must have shape ({self.n_muscles},) (kPa, flexor first), "
                             f"got {np.shape(action)}")
        a = np.where(np.isnan(a), 0.0, a)
        return np.clip(a, 0.0, self.p_limit_kpa)

    def quantise(self, a_kpa: np.ndarray) -> tuple[float, ...]:
        """DAC quantisation of clipped kPa commands -> Pa, never above the limit."""
        q, lim = self._qu, self.p_limit_kpa * 1e3
        out = []
        for x in a_kpa:
            code = round(float(x) * 1e3 / q)
            if code * q > lim + 1e-6:
                code -= 1
            out.append(code * q)
        return tuple(out)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Hold the commanded pressures (kPa) for one period; return the measured observation."""
        a = self.clean_action(action)
        u = self.quantise(a)
        th_s = self.sim.advance(u, self.period_s, self.params.sensor.latency_s)
        ang = self.sensors.angle_deg(th_s, self.period_s)
        vel = (ang - self._last_angle) / self.period_s
        self._last_angle = ang
        info = self._info()
        info["command_kpa"] = np.array(u) / 1e3
        return self._obs(ang, vel), 0.0, False, False, info

    def _obs(self, ang: float, vel: float) -> np.ndarray:
        pk = self.sensors.pressures_kpa(self.sim.p)
        return np.concatenate(([ang], [vel], pk)).astype(np.float64)

    def _info(self) -> dict:
        s = self.sim
        return {"true_angle_deg": np.array([s.th / RAD]), "true_velocity_dps": np.array([s.om / RAD]),
                "true_pressure_kpa": np.array(s.p) / 1e3, "t_s": float(s.t)}

    # ---------------------------------------------------------------------- extras
    def reachable_range_deg(self, p_limit_kpa: float | None = None) -> tuple[float, float]:
        """True static angles (deg, no hysteresis) with (0, p) and (p, 0) held, p the limit."""
        p = self.p_limit_kpa if p_limit_kpa is None else float(p_limit_kpa)
        if not 0.0 < p <= self.params.p_max / 1e3:
            raise ValueError(f"p_limit_kpa = {p} must be in (0, {self.params.p_max / 1e3:g}] kPa")
        (u,) = self.quantise(np.array([p]))
        lo = self.sim.equilibrium(0.0, u) / RAD
        hi = self.sim.equilibrium(u, 0.0) / RAD
        return float(lo), float(hi)

    def reattach(self, seed: int) -> MountDraw:
        """Re-mount (don/doff): draw a mount-layer perturbation from `seed` (< 0: none), in place."""
        if seed is None or int(seed) < 0:
            mount = MountDraw.zero()
        else:
            mount = draw_mount(self.params.preset, streams(int(seed))[1], m=self.n_muscles)
        self.set_mount(mount)
        return mount

    def set_mount(self, mount: MountDraw) -> None:
        """Apply a given mount draw to the pre-mount parameters, keeping the physical state."""
        params = apply_mount(self.base_params, mount)
        old = self.sim
        sim = MuscleSim(params, old.rng, check=self._check)
        sim.th, sim.om, sim.p, sim.z, sim.t, sim.s = old.th, old.om, list(old.p), list(old.z), old.t, old.s
        sim.hist, sim.tremor = old.hist, old.tremor
        self.sim = sim
        self.sensors.params = params
        self.mount = mount


def make_env(cfg=None, seed: int = 0, **overrides: Any) -> FingerEnv:
    """Build the simulator env from an EnvConfig (preset, participant, reattach_seed, ...)."""
    cfg = EnvConfig() if cfg is None else getattr(cfg, "env", cfg)    # a whole Config is fine too
    if not isinstance(cfg, EnvConfig):
        raise TypeError(f"make_env expects an EnvConfig (cfg.env), got {type(cfg).__name__}")
    if overrides:
        cfg = replace(cfg, **overrides)
    params, draw = participant_params(cfg.preset, cfg.participant)
    params = replace(params, dt=safe_dt(params, cfg.control_period_s))
    env = FingerEnv(params, p_limit_kpa=cfg.p_limit_kpa, period_s=cfg.control_period_s,
                    sensor_noise=cfg.sensor_noise, seed=seed, participant_draw=draw)
    if cfg.reattach_seed >= 0:
        env.reattach(cfg.reattach_seed)
    env.reset()
    return env


def settle_angle_deg(env: FingerEnv, action_kpa: Any, steps: int = 30) -> float:
    """True angle (deg) after holding an action for `steps` periods."""
    info: dict = {}
    for _ in range(steps):
        _, _, _, _, info = env.step(action_kpa)
    return float(info["true_angle_deg"][0])


__all__ = ["FingerEnv", "make_env", "settle_angle_deg"]
