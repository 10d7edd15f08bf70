"""PID tuning: Ziegler-Nichols on the simulator, or a relay test on a rig; then a bounded refinement.

Two procedures share the PID maths and the search. `tune_pid` (the simulator, the shipped gains):

1. Feedforward: hold a few differential pressures, read the settled angles, fit
   u = kff (theta - ff_center). This is the static map the feedback then only corrects.
2. Ultimate gain Ku and period Tu the way Ziegler and Nichols measured them: a P-only loop
   (with the feedforward) on a mid-range set-point, the gain raised geometrically and then
   bisected until the angle oscillates steadily. A relay experiment (Astrom-Hagglund:
   effort u_ff +/- d switched on the error's sign, Ku = 4 d / (pi a)) is recorded as a
   cross-check only: on this sampled loop with hysteresis its describing-function estimate
   is off (1.8x the swept Ku on the manipulator, whose ZN gains then oscillated), so the
   sweep is what is used.
3. Classic Ziegler-Nichols PID: kp = 0.6 Ku, Ti = Tu / 2, Td = Tu / 8 (ki = kp / Ti, kd = kp Td).
4. Refinement (what the paper did by hand in a few trials): a coordinate search over kp, ki,
   kd, kff and the co-contraction floor, multiplying each by 1.5 / 1/1.5 (then smaller
   steps) and keeping a change when the mean MSE on a tuning set drops. The tuning set is
   seeded and of the same families as the evaluation suite, but never its files, so the
   reported suite MSE is not tuned on. Bounded by a wall-clock budget.

`tune_relay` (a rig, or the simulator or emulator the same way): a person's finger may not be
driven into a sustained P-only oscillation, so the relay experiment, whose limit cycle is bounded
by the relay amplitude, gives Ku and Tu; the holds and the relay stay within the user's pressure
limit and target range (an experiment that leaves the range is stopped and redone smaller). The
start gains follow from them by `relay_start`; the same coordinate search then runs on one short
tuning trajectory within the range, bounded by the time on the rig (device time: steps x period
plus the vented settle of each reset). A safe state (the env's SafetyWrapper vents and cuts the
episode short) stops the tuning with the best gains found so far.

Whole episodes are stepped by a rollout function passed in by the caller,
`rollout(tracking_env, controller, trajectory, seed) -> log` with `log.mse` and `log.n_steps`
(`tracker_lite.run.rollout.run_episode`): control/ holds the maths and the search, not the driver.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import numpy as np

from ..envs.safety import SafeStateError
from ..envs.tracking import TrackingEnv
from ..task import generate as g
from ..task.trajectory import Trajectory, from_angles
from .pid import PIDController, PIDGains

SEARCH_KEYS = ("kp", "ki", "kd", "kff", "floor_kpa")
Rollout = Callable[..., object]          # (tracking_env, controller, trajectory, seed) -> log (.mse, .n_steps)


class TuningStopped(RuntimeError):
    """The env stopped the tuning (a safe state: the muscles were vented); `reason` is its tag."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def _step(env, pressures: np.ndarray):
    """One checked step: a truncated step (the safety wrapper's safe state) stops the tuning."""
    obs, _, _, truncated, info = env.step(pressures)
    if truncated:
        raise TuningStopped(str(info.get("safe_state", "truncated")),
                            str(info.get("safe_state_message", "the env ended the experiment")))
    return obs


def _hold(env, pressures: np.ndarray, steps: int, bounds: tuple[float, float] | None = None) -> np.ndarray:
    """Apply constant pressures for up to `steps` periods; measured angles of joint 0 ((k,), k <= steps).

    With `bounds`, the hold ends at the first angle outside them (the experiment left the range).
    """
    out = []
    for _ in range(steps):
        obs = _step(env, pressures)
        out.append(float(obs[0]))
        if bounds is not None and not bounds[0] <= obs[0] <= bounds[1]:
            break
    return np.asarray(out)


def _pair(u: float, floor: float, p_lim: float) -> np.ndarray:
    return np.clip(np.array([floor + max(u, 0.0), floor + max(-u, 0.0)]), 0.0, p_lim)


def identify_feedforward(env, floor: float, p_lim: float, efforts=(0, 60, 120, 0, -60, -120, 0),
                         hold_steps: int = 25, bounds: tuple[float, float] | None = None) -> dict:
    """Fit u = kff (theta - center) from settled angles under constant efforts (kPa).

    With `bounds` (the target range), a hold that leaves them is cut short, left out of the fit, and
    the larger efforts in its direction are skipped.
    """
    env.reset(seed=0)
    us, th, skipped = [], [], []
    blocked = {1.0: False, -1.0: False}
    for u in efforts:
        side = float(np.sign(u)) or 1.0
        if u != 0 and blocked[side]:
            skipped.append(float(u))
            continue
        a = _hold(env, _pair(float(u), floor, p_lim), hold_steps, bounds)
        if len(a) < hold_steps:                                             # left the range: not a settled angle
            skipped.append(float(u))
            blocked[side] = u != 0 or blocked[side]
            continue
        us.append(float(u))
        th.append(float(np.mean(a[-5:])))
    if len(set(us)) < 2:
        raise RuntimeError(f"feedforward: fewer than two efforts held the joint inside {bounds} "
                           f"(skipped {skipped} kPa); check the calibrated range and the pressure limit")
    us, th = np.array(us), np.array(th)
    A = np.stack([th, np.ones_like(th)], axis=1)
    (slope, icpt), *_ = np.linalg.lstsq(A, us, rcond=None)                 # u = slope theta + icpt
    kff = float(slope) if slope > 0 else 0.0
    center = float(-icpt / slope) if slope > 0 else float(np.mean(th))
    out = {"kff": kff, "ff_center_deg": center, "efforts_kpa": us.tolist(), "angles_deg": th.tolist()}
    if skipped:
        out["skipped_efforts_kpa"] = skipped
    return out


class RelayTooLarge(RuntimeError):
    """The relay's oscillation left the allowed band around the set-point."""


def relay_experiment(env, setpoint: float, ff: dict, floor: float, p_lim: float, relay_kpa: float = 40.0,
                     band_deg: float = 0.5, steps: int = 160, skip: int = 60, settle: int = 20,
                     max_dev_deg: float | None = None) -> dict:
    """Relay feedback around `setpoint`; returns Ku, Tu and the limit cycle's amplitude.

    With `max_dev_deg`, the experiment stops (RelayTooLarge) as soon as the angle strays further
    than that from the set-point, so the caller can retry with a smaller relay.
    """
    env.reset(seed=1)
    u_ff = ff["kff"] * (setpoint - ff["ff_center_deg"])
    sign, angles = 1.0, np.empty(steps)
    obs = _hold(env, _pair(u_ff, floor, p_lim), settle)[-1:]                 # settle near the set-point first
    theta = float(obs[0])
    for k in range(steps):
        e = setpoint - theta
        if e > band_deg:
            sign = 1.0
        elif e < -band_deg:
            sign = -1.0
        o = _step(env, _pair(u_ff + sign * relay_kpa, floor, p_lim))
        theta = angles[k] = float(o[0])
        if max_dev_deg is not None and abs(theta - setpoint) > max_dev_deg:
            raise RelayTooLarge(f"relay {relay_kpa:g} kPa: angle {theta:.1f} deg, more than {max_dev_deg:.1f} deg "
                                f"from the set-point {setpoint:.1f} deg")
    tail = angles[skip:] - setpoint
    up = [i + tail[i] / (tail[i] - tail[i + 1]) for i in range(len(tail) - 1) if tail[i] < 0 <= tail[i + 1]]
    amp = 0.5 * float(tail.max() - tail.min())
    if len(up) < 3 or amp <= 1e-6:
        raise RuntimeError(f"relay experiment found no limit cycle (amplitude {amp:.3g} deg, {len(up)} crossings)")
    period_s = float(np.mean(np.diff(up))) * float(env.period_s)
    ku = 4.0 * relay_kpa / (np.pi * amp)
    return {"ku_kpa_per_deg": float(ku), "tu_s": period_s, "amplitude_deg": amp, "relay_kpa": relay_kpa,
            "setpoint_deg": setpoint, "cycles": len(up) - 1}


def _p_only_trial(env, kp: float, setpoint: float, ff: dict, floor: float, p_lim: float, steps: int, seed: int) -> dict:
    """P-only closed loop (with the feedforward) on a constant set-point; is the tail a sustained oscillation?"""
    pid = PIDController(PIDGains(kp=kp, ki=0.0, kd=0.0, kff=ff["kff"], ff_center_deg=ff["ff_center_deg"],
                                 floor_kpa=floor), env.n_joints, env.n_muscles, p_lim, env.period_s)
    obs, _ = env.reset(seed=seed)
    tau = np.array([setpoint, 0.0] * 3, dtype=np.float64)
    angles = np.empty(steps)
    for k in range(steps):
        obs, *_ = env.step(pid.act(obs, tau))
        angles[k] = obs[0]
    half = steps // 4
    prev, last = angles[-2 * half:-half], angles[-half:]
    amp_prev, amp_last = 0.5 * np.ptp(prev), 0.5 * np.ptp(last)
    x = last - last.mean()
    ups = [i + x[i] / (x[i] - x[i + 1]) for i in range(len(x) - 1) if x[i] < 0 <= x[i + 1]]
    sustained = bool(amp_last >= 2.0 and amp_last >= 0.8 * amp_prev and len(ups) >= 3)
    period = float(np.mean(np.diff(ups))) * float(env.period_s) if len(ups) >= 2 else float("nan")
    return {"kp": kp, "sustained": sustained, "amplitude_deg": float(amp_last), "period_s": period}


def ultimate_gain_sweep(env, setpoint: float, ff: dict, floor: float, p_lim: float, k0: float = 0.5,
                        factor: float = 1.25, k_max: float = 1000.0, steps: int = 120, bisections: int = 6) -> dict:
    """Ziegler-Nichols' own experiment: raise a P-only gain until the loop oscillates steadily.

    Geometric sweep, then bisection between the last stable and the first oscillating gain;
    Ku is the smallest oscillating gain found and Tu that oscillation's period.
    """
    k, stable, trials = k0, None, []
    while True:
        r = _p_only_trial(env, k, setpoint, ff, floor, p_lim, steps, seed=len(trials))
        trials.append(r)
        if r["sustained"]:
            break
        stable, k = k, k * factor
        if k > k_max:
            raise RuntimeError(f"no sustained oscillation with P gains up to {k_max:g} kPa/deg")
    lo, hi, best = (stable if stable is not None else k / factor), k, r
    for _ in range(bisections):
        mid = float(np.sqrt(lo * hi))
        r = _p_only_trial(env, mid, setpoint, ff, floor, p_lim, steps, seed=len(trials))
        trials.append(r)
        if r["sustained"]:
            hi, best = mid, r
        else:
            lo = mid
    return {"ku_kpa_per_deg": float(hi), "tu_s": best["period_s"], "amplitude_deg": best["amplitude_deg"],
            "last_stable_kpa_per_deg": float(lo), "setpoint_deg": setpoint, "trials": len(trials)}


def zn_classic(ku: float, tu: float) -> dict:
    """Classic Ziegler-Nichols PID rule: kp = 0.6 Ku, Ti = Tu/2, Td = Tu/8."""
    kp = 0.6 * ku
    return {"kp": kp, "ki": kp / (tu / 2.0), "kd": kp * tu / 8.0}


def tuning_set(kind: str, lo: float, hi: float, seed: int = 12345, n_steps: int = 150) -> list[Trajectory]:
    """Seeded tuning trajectories of the suite's families (not the suite's files)."""
    rng = np.random.default_rng(seed)
    mid, half = 0.5 * (lo + hi), 0.4 * (hi - lo)
    if kind == "manip":
        return [g.random_moves(rng, n_steps, lo, hi, 2.0), g.random_moves(rng, n_steps, lo, hi, 4.0),
                g.constant_velocity(n_steps, lo + 5, hi - 5, 50.0, start_deg=mid),
                g.staircase(n_steps, lo, hi, 10.0, 20, mid), g.sine(n_steps, mid, half, 6.0)]
    return [g.human_like(rng, n_steps, s, lo, hi) for s in g.HUMAN_SPEEDS] + [
        g.staircase(n_steps, lo + 5, hi - 5, 6.0, 30, lo + 5)]


class GuardedPID(PIDController):
    """A candidate PID that gives up when the joint heads out of `bounds` (deg).

    From then on it commands both muscles at the co-contraction floor (the joint relaxes towards the
    middle of its range) and `gave_up` is set: the candidate scores infinite MSE. An unstable candidate
    on a rig is stopped this way, inside the target range, before the safety wrapper's hard range vents.
    """

    def __init__(self, *args, bounds: tuple[float, float], **kw):
        self.bounds = bounds
        super().__init__(*args, **kw)

    def reset(self) -> None:
        super().reset()
        self.gave_up = False

    def act(self, obs, tau_raw) -> np.ndarray:
        angle = np.asarray(obs, np.float64)[:self.n]            # the angle itself: on a fast step the velocity
        if np.any(angle < self.bounds[0]) or np.any(angle > self.bounds[1]):   # predicts overshoots that never come
            self.gave_up = True
        if self.gave_up:
            return np.clip(np.full(self.m, self.gains.floor_kpa), 0.0, self.p_limit)
        return super().act(obs, tau_raw)


def mean_mse(tracking_env, gains: PIDGains, trajs: list[Trajectory], p_lim, rollout: Rollout, seed: int = 0,
             bounds: tuple[float, float] | None = None) -> float:
    """Mean MSE of a PID with `gains` over `trajs` (same env seed for every candidate).

    With `bounds`, a candidate whose joint heads out of them is stopped and scores inf (GuardedPID).
    An episode the env cut short (a safe state) raises TuningStopped: its MSE says nothing about the gains.
    """
    dims = (tracking_env.n_joints, tracking_env.n_muscles, p_lim, tracking_env.period_s)
    pid = PIDController(gains, *dims) if bounds is None else GuardedPID(gains, *dims, bounds=bounds)
    vals = []
    for i, tr in enumerate(trajs):
        log = rollout(tracking_env, pid, tr, seed=seed + i)
        if getattr(pid, "gave_up", False):
            return float("inf")
        if log.n_steps < tr.n_steps:
            latched = getattr(tracking_env, "latched", None)
            raise TuningStopped(getattr(latched, "reason", "truncated"),
                                str(latched) if latched is not None else
                                f"episode {tr.name} ended after {log.n_steps} of {tr.n_steps} rows")
        vals.append(log.mse)
    m = float(np.mean(vals))
    return m if np.isfinite(m) else float("inf")


def refine(tracking_env, gains: PIDGains, trajs: list[Trajectory], p_lim, rollout: Rollout, budget_s: float = 120.0,
           log: Callable[[str], None] = lambda s: None, max_evals: int = 400, accept_rel: float = 2e-3,
           out_of_budget: Callable[[], bool] | None = None,
           on_improve: Callable[[PIDGains, float], None] | None = None,
           bounds: tuple[float, float] | None = None, start_mse: float | None = None) -> tuple[PIDGains, dict]:
    """Coordinate search over SEARCH_KEYS with multiplicative steps, bounded by budget_s seconds and max_evals.

    A candidate is kept when it lowers the mean MSE by more than `accept_rel` (relative): on a rig,
    where no two episodes see the same noise, that margin keeps the search from following noise.
    `out_of_budget()` (e.g. time on the rig) may stop it before an evaluation; `on_improve(gains, mse)`
    is called with every kept candidate (to save it); `bounds` stops candidates that leave them (GuardedPID).
    `start_mse`, if given, is the start gains' score already measured. A safe state during an evaluation stops the
    search with the best gains so far (stopped_by "safe_state: <reason>").
    """
    t0 = time.monotonic()
    best, evals, history, stopped = gains, 0, [], None

    def spent() -> str | None:
        if time.monotonic() - t0 >= budget_s:
            return "budget"
        if evals >= max_evals:
            return "max_evals"
        if out_of_budget is not None and out_of_budget():
            return "rig_time"
        return None

    try:
        best_mse = mean_mse(tracking_env, gains, trajs, p_lim, rollout, bounds=bounds) if start_mse is None else start_mse
    except (TuningStopped, SafeStateError) as e:
        return gains, {"mse_before": None, "mse_after": None, "evaluations": 0, "history": [],
                       "stopped_by": f"safe_state: {e.reason}", "seconds": round(time.monotonic() - t0, 2)}
    start_mse, evals = best_mse, 1
    if on_improve is not None and np.isfinite(best_mse):
        on_improve(best, best_mse)
    log(f"refine: start mean MSE {best_mse:.2f} deg^2")
    for factor in (1.5, 1.22, 1.1):
        improved = True
        while improved and stopped is None:
            improved = False
            for key in SEARCH_KEYS:
                for f in (factor, 1.0 / factor):
                    stopped = spent()
                    if stopped is not None:
                        break
                    val = getattr(best, key) * f
                    if key == "floor_kpa":
                        val = float(np.clip(val if getattr(best, key) > 0 else 5.0, 0.0, 0.5 * float(np.min(p_lim))))
                    cand = best.replace(**{key: val})
                    try:
                        m = mean_mse(tracking_env, cand, trajs, p_lim, rollout, bounds=bounds)
                    except (TuningStopped, SafeStateError) as e:
                        stopped = f"safe_state: {e.reason}"
                        log(f"refine: stopped by a safe state ({e}); keeping the best gains so far")
                        break
                    evals += 1
                    if m < best_mse * (1 - accept_rel):                 # keep only real gains
                        best, best_mse, improved = cand, m, True
                        history.append({"key": key, "value": val, "mse": m})
                        log(f"refine: {key} -> {val:.4g}: mean MSE {m:.2f}")
                        if on_improve is not None:
                            on_improve(best, best_mse)
                        break
                if stopped is not None:
                    break
        if stopped is not None:
            break
    finite = lambda x: float(x) if np.isfinite(x) else None     # noqa: E731 - JSON has no inf
    info = {"mse_before": finite(start_mse), "mse_after": finite(best_mse), "evaluations": evals,
            "seconds": round(time.monotonic() - t0, 2), "budget_s": finite(budget_s), "max_evals": max_evals,
            "accept_rel": accept_rel, "stopped_by": stopped or "converged", "history": history}
    return best, info


def fitting_of(cfg) -> dict:
    """What a PID's gains were tuned for: the plant, the participant and the fitting (a user's frame)."""
    e, t = cfg.env, cfg.task
    return {"preset": e.preset, "participant": e.participant, "reattach_seed": int(e.reattach_seed),
            "user": getattr(e, "user", "") or "", "zero_offset_deg": round(float(getattr(e, "zero_offset_deg", 0.0)), 3),
            "p_limit_kpa": float(e.p_limit_kpa), "angle_range_deg": [float(t.angle_min_deg), float(t.angle_max_deg)]}


def same_fitting(record: dict, cfg) -> bool:
    """Were the gains of a tuning `record` tuned for the plant, participant and fitting of `cfg`?

    Records from before `fitting` was saved are matched on their env section (preset, participant, re-attachment).
    """
    want = fitting_of(cfg)
    have = record.get("fitting")
    if have is None:
        env = record.get("env", {})
        have = {"preset": env.get("preset"), "participant": env.get("participant"),
                "reattach_seed": env.get("reattach_seed"), "user": env.get("user", ""),
                "zero_offset_deg": round(float(env.get("zero_offset_deg", 0.0)), 3),
                "p_limit_kpa": env.get("p_limit_kpa"), "angle_range_deg": want["angle_range_deg"]}
    return all(have.get(k) == v for k, v in want.items())


def tune_pid(cfg, make_env: Callable[[], object], rollout: Rollout, budget_s: float = 120.0,
             log: Callable[[str], None] = print, max_evals: int = 400) -> dict:
    """Full procedure on fresh simulator envs from `make_env()`; returns a JSON-ready record with "gains"."""
    env = make_env()
    p_lim = float(np.min(np.minimum(np.asarray(env.p_limit_kpa, np.float64), cfg.env.p_limit_kpa)))
    floor = PIDGains().floor_kpa
    ff = identify_feedforward(env, floor, p_lim)
    log(f"feedforward: kff {ff['kff']:.3g} kPa/deg around {ff['ff_center_deg']:.2f} deg")
    lo, hi = cfg.task.angle_min_deg, cfg.task.angle_max_deg
    sweep = ultimate_gain_sweep(env, 0.5 * (lo + hi), ff, floor, p_lim)
    log(f"P-only sweep: Ku {sweep['ku_kpa_per_deg']:.3g} kPa/deg, Tu {sweep['tu_s']:.3g} s "
        f"(oscillation amplitude {sweep['amplitude_deg']:.2f} deg, {sweep['trials']} trials)")
    try:                                              # cross-check only: the describing-function estimate
        relay = relay_experiment(env, 0.5 * (lo + hi), ff, floor, p_lim)
        log(f"relay cross-check: Ku {relay['ku_kpa_per_deg']:.3g} kPa/deg, Tu {relay['tu_s']:.3g} s")
    except RuntimeError as e:
        relay = {"error": str(e)}
    zn = zn_classic(sweep["ku_kpa_per_deg"], sweep["tu_s"])
    log(f"Ziegler-Nichols: kp {zn['kp']:.3g}, ki {zn['ki']:.3g}, kd {zn['kd']:.3g}")
    zn_gains = PIDGains(kp=zn["kp"], ki=zn["ki"], kd=zn["kd"], kff=ff["kff"], ff_center_deg=ff["ff_center_deg"],
                        floor_kpa=floor)
    tracking = TrackingEnv(env, cfg.task)
    trajs = tuning_set(cfg.env.preset, lo, hi)
    gains, ref = refine(tracking, zn_gains, trajs, p_lim, rollout, budget_s, log, max_evals)
    return {"gains": gains.to_dict(), "zn_gains": zn_gains.to_dict(), "method": "sweep", "ultimate": sweep,
            "relay": relay, "feedforward": ff, "refine": ref, "preset": cfg.preset, "env": asdict(cfg.env),
            "fitting": fitting_of(cfg), "tuning_set": [t.source for t in trajs],
            "made_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


# ----------------------------------------------------------------------------------- on a rig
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
        for _ in range(4):             # a start that leaves the range: back off the feedback before searching
            if clock.used_s + cost > rig_s:
                break
            start_mse = mean_mse(tracking, start, [traj], p_lim, rollout, bounds=bounds)
            if np.isfinite(start_mse):
                break
            start = start.replace(kp=0.5 * start.kp, ki=0.5 * start.ki, kd=0.5 * start.kd)
            start_mse = None
            log(f"start gains left the range: feedback halved (kp {start.kp:.3g})")
    except (TuningStopped, SafeStateError) as e:
        stopped = f"safe_state: {e.reason}"
        log(f"refine: stopped by a safe state ({e}); keeping the relay's start gains")
    record["start_gains"] = start.to_dict()
    if stopped is None:
        gains, ref = refine(tracking, start, [traj], p_lim, rollout, float("inf"), log, max_evals, accept_rel,
                            out_of_budget=lambda: clock.used_s + cost > rig_s, on_improve=progress, bounds=bounds,
                            start_mse=start_mse if start_mse is not None else float("inf"))
    else:
        gains, ref = start, {"mse_before": None, "mse_after": None, "evaluations": 0, "history": [],
                             "stopped_by": stopped}
    record.update(gains=gains.to_dict(), refine=ref, rig_s_used=round(clock.used_s, 1),
                  complete=not ref["stopped_by"].startswith("safe_state"),
                  made_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return record
