"""PID tuning on a rig: a relay test within the user's limits, then a search bounded by time on the rig.

A person's finger may not be driven into a sustained P-only oscillation, so the relay experiment
(Astrom-Hagglund), whose limit cycle is bounded by the relay amplitude, gives Ku and Tu; the holds
and the relay stay within the user's pressure limit and target range (an experiment that leaves
the range is stopped and redone smaller). The start gains follow from them by `relay_start`; the
coordinate search of tune.py then runs on one short tuning trajectory within the range, bounded
by the time on the rig (device time: steps x period plus the vented settle of each reset), each
candidate stopped if the joint heads out of the range (GuardedPID). A safe state (the env's
SafetyWrapper vents and cuts the episode short) stops the tuning with the best gains found so far.
The same procedure runs on the simulator and behind the emulator's pty.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import numpy as np

from ..envs.safety import SafeStateError
from ..envs.tracking import TrackingEnv
from ..task.trajectory import Trajectory, from_angles
from .pid import PIDGains
from .tune import (RelayTooLarge, Rollout, TuningStopped, fitting_of, identify_feedforward, mean_mse, refine,
                   relay_experiment, zn_classic)


class RigClock:
    """Device time an env has used: steps x period, plus the vented settle of each reset after the first."""

    def __init__(self, env):
        self.env = env
        self.steps = 0
        self.resets = 0

    def __getattr__(self, name: str):                 # n_joints, period_s, p_limit_kpa, latched, vent ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def used_s(self) -> float:
        settle = float(getattr(self.env, "settle_s", 0.0) or 0.0)
        return self.steps * float(self.env.period_s) + max(0, self.resets - 1) * settle

    def reset(self, seed=None, options=None):
        self.resets += 1
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.steps += 1
        return self.env.step(action)


def rig_tuning_trajectory(lo: float, hi: float) -> Trajectory:
    """One 10 s target exercising what the suites ask inside [lo, hi]: a hold, steps, a slow reach, a sine.

    Short, so that a rig's refinement affords some twenty evaluations in five minutes.
    """
    span, mid = hi - lo, 0.5 * (lo + hi)
    up, down, top = mid + 0.15 * span, mid - 0.15 * span, mid + 0.3 * span
    reach = down + (top - down) * (lambda s: 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)(np.arange(1, 26) / 25)
    parts = [np.full(8, mid), np.full(15, up), np.full(15, down), reach, np.full(10, top),
             mid + 0.3 * span * np.cos(2 * np.pi * np.arange(1, 28) * 0.1 / 1.8)]
    a = np.clip(np.concatenate(parts), lo, hi)                                  # (100,)
    return from_angles("rig_tuning", a, source=f"rig_tuning(hold, steps, min-jerk reach, sine; range=[{lo:g}, {hi:g}])")


KFF_START = 0.5             # the static map from holds overstates the feedforward a loop needs (hysteresis): the
                            # refined kff of both simulator presets is 0.3-0.45 x the identified one
FLOOR_START = 0.15          # co-contraction, x the pressure limit: the refined floor of both presets is 45-50 kPa
                            # at 300 kPa (a stiffer, better damped joint), where the default 20 kPa rings
GUARD_MARGIN_DEG = 3.0       # a candidate stops this far outside the target range (the hard range is 10 deg out)


def relay_start(ku: float, tu: float) -> dict:
    """Start gains from a relay test: kp = 0.33 Ku, Ti = Tu / 2, Td = Tu / 8.

    Classic ZN (kp = 0.6 Ku) from the relay's Ku oscillates on the manipulator (its describing-function
    Ku is 1.8x the swept one); the refined gains of both simulator presets sit at kp 0.2-0.45 Ku_relay
    with ki / kp near 2 / Tu and kd / kp near Tu / 10, so the search starts there, not from an
    oscillating loop on a person's finger.
    """
    kp = 0.33 * ku
    return {"kp": kp, "ki": kp / (tu / 2.0), "kd": kp * tu / 8.0}


def tune_relay(cfg, env, rollout: Rollout, rig_s: float = 300.0, log: Callable[[str], None] = print,
               max_evals: int = 400, accept_rel: float = 0.03,
               on_progress: Callable[[dict], None] | None = None) -> dict:
    """Relay test, then a refinement bounded by `rig_s` seconds of device time, on `env` (rig or simulator).

    `env` should be a SafetyWrapper (it clamps to the user's limit, gates the range, vents on faults).
    Returns the record (as `tune_pid`'s, "method": "relay"); `on_progress(record)` gets it after the
    relay and after every kept candidate, with "complete": False, so a caller can save it at once.
    A safe state before the first gains raises TuningStopped; after it the record keeps the best so far.
    """
    ident_s = (7 * 20 + 20 + 120) * float(env.period_s)
    if rig_s < ident_s:
        raise ValueError(f"{rig_s:g} s on the rig: the holds and the relay test alone take about {ident_s:.0f} s; "
                         "allow more time")
    clock = RigClock(env)
    p_lim = float(np.min(np.minimum(np.asarray(env.p_limit_kpa, np.float64), cfg.env.p_limit_kpa)))
    lo, hi = (float(x) for x in getattr(env, "angle_range_deg", (cfg.task.angle_min_deg, cfg.task.angle_max_deg)))
    floor = PIDGains().floor_kpa
    scale = min(1.0, (p_lim - floor) / 140.0)                    # the efforts fit under a low pressure limit
    efforts = tuple(round(u * scale, 1) for u in (0, 60, 120, 0, -60, -120, 0))
    ff = identify_feedforward(clock, floor, p_lim, efforts=efforts, hold_steps=20, bounds=(lo, hi))
    log(f"feedforward: kff {ff['kff']:.3g} kPa/deg around {ff['ff_center_deg']:.2f} deg ({clock.used_s:.0f} s on the rig)")
    setpoint, relay_kpa, relay = 0.5 * (lo + hi), 40.0 * scale, None
    for _ in range(4):                                           # a limit cycle within a quarter of the range
        try:
            relay = relay_experiment(clock, setpoint, ff, floor, p_lim, relay_kpa, steps=120, skip=40,
                                     max_dev_deg=0.25 * (hi - lo))
            break
        except RelayTooLarge as e:
            log(f"relay: {e}; halving the relay")
            relay_kpa *= 0.5
    if relay is None:
        raise RuntimeError(f"relay: no limit cycle within {0.25 * (hi - lo):.1f} deg of {setpoint:.1f} deg "
                           f"down to a {relay_kpa * 2:g} kPa relay")
    log(f"relay: Ku {relay['ku_kpa_per_deg']:.3g} kPa/deg, Tu {relay['tu_s']:.3g} s, amplitude "
        f"{relay['amplitude_deg']:.2f} deg ({clock.used_s:.0f} s on the rig)")
    zn = zn_classic(relay["ku_kpa_per_deg"], relay["tu_s"])
    st = relay_start(relay["ku_kpa_per_deg"], relay["tu_s"])
    zn_gains = PIDGains(kp=zn["kp"], ki=zn["ki"], kd=zn["kd"], kff=ff["kff"], ff_center_deg=ff["ff_center_deg"],
                        floor_kpa=floor)
    start = zn_gains.replace(kff=KFF_START * ff["kff"], floor_kpa=FLOOR_START * p_lim, **st)
    traj = rig_tuning_trajectory(lo, hi)
    cost = traj.n_steps * float(env.period_s) + float(getattr(env, "settle_s", 0.0) or 0.0)
    record = {"gains": start.to_dict(), "zn_gains": zn_gains.to_dict(), "start_gains": start.to_dict(),
              "method": "relay", "relay": relay, "feedforward": ff, "refine": None, "preset": cfg.preset,
              "env": asdict(cfg.env), "fitting": fitting_of(cfg), "tuning_set": [traj.source],
              "rig_budget_s": rig_s, "complete": False, "made_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}

    def progress(gains: PIDGains, mse: float) -> None:
        record.update(gains=gains.to_dict(), tuning_mse=mse, rig_s_used=round(clock.used_s, 1))
        if on_progress is not None:
            on_progress(dict(record))

    if on_progress is not None:
        on_progress(dict(record))
    bounds = (lo - GUARD_MARGIN_DEG, hi + GUARD_MARGIN_DEG)
    tracking = TrackingEnv(clock, cfg.task)
    start_mse, stopped = None, None
    try:
        if clock.used_s + cost <= rig_s:
            start_mse = mean_mse(tracking, start, [traj], p_lim, rollout, bounds=bounds)
            if np.isfinite(start_mse):
                progress(start, start_mse)
        base = start                   # the feedback x1/2, x1/4, x1/8, the best kept: a start that leaves the range,
        for f in (0.5, 0.25, 0.125):   # or rings where the relay's small cycle did not (large commands reshaped by
            if start_mse is None or clock.used_s + cost > rig_s:     # the safety wrapper's range gate, more loop
                break                                                # delay), is far from where one gain at a
                                                                     # time helps; half may ring where a quarter does not
            cand = base.replace(kp=f * base.kp, ki=f * base.ki, kd=f * base.kd)
            m = mean_mse(tracking, cand, [traj], p_lim, rollout, bounds=bounds)
            if m < start_mse * (1 - accept_rel) or not np.isfinite(start_mse):
                start, start_mse = cand, m
                log(f"start: feedback x{f:g} (kp {start.kp:.3g}): tuning MSE {m:.2f}")
                if np.isfinite(m):
                    progress(start, m)
    except (TuningStopped, SafeStateError) as e:
        stopped = f"safe_state: {e.reason}"
        log(f"refine: stopped by a safe state ({e}); keeping the best start gains so far")
    record["start_gains"] = start.to_dict()
    if stopped is None:
        gains, ref = refine(tracking, start, [traj], p_lim, rollout, float("inf"), log, max_evals, accept_rel,
                            out_of_budget=lambda: clock.used_s + cost > rig_s, on_improve=progress, bounds=bounds,
                            start_mse=start_mse if start_mse is not None and np.isfinite(start_mse) else float("inf"))
    else:
        gains, ref = start, {"mse_before": None, "mse_after": None, "evaluations": 0, "history": [],
                             "stopped_by": stopped}
    record.update(gains=gains.to_dict(), refine=ref, rig_s_used=round(clock.used_s, 1),
                  complete=not ref["stopped_by"].startswith("safe_state"),
                  made_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return record
