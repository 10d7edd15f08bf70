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
   kd, kff, the velocity feedforward kv and the co-contraction floor, multiplying each by 1.5 / 1/1.5 (then smaller
   steps) and keeping a change when the mean MSE on a tuning set drops. The tuning set is
   seeded and of the same families as the evaluation suite, but never its files, so the
   reported suite MSE is not tuned on. Bounded by a wall-clock budget.

`tune_rig.tune_relay` (a rig, or the simulator or emulator the same way) uses the relay
experiment instead of the sweep, and the same search bounded by the time on the rig.

Whole episodes are stepped by a rollout function passed in by the caller,
`rollout(tracking_env, controller, trajectory, seed) -> log` with `log.mse` and `log.n_steps`
(`tracker_lite.run.driver.run_episode`): control/ holds the maths and the search, not the driver.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Callable

import numpy as np

from ..envs.safety import SafeStateError
from ..envs.tracking import TrackingEnv
from ..task import generate as g
from ..task.trajectory import Trajectory
from .pid import PIDController, PIDGains

SEARCH_KEYS = ("kp", "ki", "kd", "kff", "kv", "floor_kpa")
CONFIRM_SEED = 100          # run k of a confirmed candidate uses env seeds from k x this (a rig has no seeds)
KV_START_S = 0.1            # a zero velocity feedforward is first tried at kv = this x kff (one control period)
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


class NoLimitCycle(RuntimeError):
    """The relay did not move the joint through the set-point steadily (e.g. a sticking joint held it)."""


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
        raise NoLimitCycle(f"relay {relay_kpa:g} kPa: no limit cycle (amplitude {amp:.3g} deg, {len(up)} crossings)")
    period_s = float(np.mean(np.diff(up))) * float(env.period_s)
    ku = 4.0 * relay_kpa / (np.pi * amp)
    return {"ku_kpa_per_deg": float(ku), "tu_s": period_s, "amplitude_deg": amp, "relay_kpa": relay_kpa,
            "setpoint_deg": setpoint, "cycles": len(up) - 1}


class NoStepResponse(RuntimeError):
    """A step test did not move the joint enough to identify a model, within the pressure limit and the range."""


def step_test(env, setpoint: float, ff: dict, floor: float, p_lim: float, step_kpa: float, direction: float,
              steps: int = 40, settle: int = 20, bounds: tuple[float, float] | None = None) -> dict:
    """Open-loop step: hold the feedforward of `setpoint`, then add `direction * step_kpa` for `steps` periods.

    The hold ends early when the angle leaves `bounds`. Returns the effort change, the angle before (mean of
    the hold's last readings) and the readings after the step, one per period."""
    env.reset(seed=2)
    u0 = ff["kff"] * (setpoint - ff["ff_center_deg"])
    before = _hold(env, _pair(u0, floor, p_lim), settle, bounds)
    du = float(direction) * float(step_kpa)
    after = _hold(env, _pair(u0 + du, floor, p_lim), steps, bounds) if len(before) == settle else np.empty(0)
    return {"u0_kpa": float(u0), "du_kpa": du, "y0_deg": float(np.mean(before[-5:])), "angles_deg": after.tolist(),
            "left_range": bool(len(before) < settle or len(after) < steps), "period_s": float(env.period_s)}


def _crossing(frac: np.ndarray, level: float, period: float) -> float:
    """First time (s after the step) at which `frac` reaches `level`, interpolated between readings."""
    k = int(np.argmax(frac >= level))
    if frac[k] < level:
        return float("nan")
    f0 = frac[k - 1] if k > 0 else 0.0
    return period * (k + (level - f0) / max(frac[k] - f0, 1e-12))     # reading k is at (k + 1) periods


def fit_fopdt(step: dict) -> dict:
    """First order plus dead time from one step test: K (deg/kPa), tau and theta (s), by the two-point method
    (the 28.3 % and 63.2 % crossings: tau = 1.5 (t63 - t28), theta = t63 - tau). A step that left the range is
    read up to where it was cut, which understates K (and so errs towards gentler gains)."""
    y = np.asarray(step["angles_deg"], np.float64) - step["y0_deg"]
    if len(y) < 6:
        raise NoStepResponse(f"step {step['du_kpa']:+g} kPa: the joint left the range within {len(y)} readings")
    final = float(np.mean(y[-3:])) if step["left_range"] else float(np.mean(y[-5:]))
    if final * step["du_kpa"] <= 0:
        raise NoStepResponse(f"step {step['du_kpa']:+g} kPa: the joint moved {final:+.2f} deg, not with the step")
    frac = y / final
    t28, t63 = _crossing(frac, 0.283, step["period_s"]), _crossing(frac, 0.632, step["period_s"])
    tau = max(1.5 * (t63 - t28), 0.5 * step["period_s"])
    return {"k_deg_per_kpa": final / step["du_kpa"], "tau_s": float(tau), "theta_s": float(max(t63 - tau, 0.0)),
            "move_deg": final}


def simc_pid(k: float, tau: float, theta: float, period: float) -> dict:
    """SIMC (Skogestad) PI for a FOPDT model with the closed-loop time constant tau_c = theta, plus the IMC
    derivative time tau theta / (2 tau + theta). The sampling adds half a period of dead time (zero-order hold),
    and tau_c is at least one period."""
    th = theta + 0.5 * period
    tc = max(th, period)
    kp = tau / (k * (tc + th))
    ti = min(tau, 4.0 * (tc + th))
    td = tau * th / (2.0 * tau + th)
    return {"kp": float(kp), "ki": float(kp / ti), "kd": float(kp * td)}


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
           bounds: tuple[float, float] | None = None, start_mse: float | None = None,
           confirm: int = 1) -> tuple[PIDGains, dict]:
    """Coordinate search over SEARCH_KEYS with multiplicative steps, bounded by budget_s seconds and max_evals.

    A candidate is kept when it lowers the mean MSE by more than `accept_rel` (relative): on a rig,
    where no two episodes see the same noise, that margin keeps the search from following noise.
    With `confirm` > 1 (a rig), a candidate that passes is run again up to `confirm` runs in all and kept only
    if the mean of its runs still passes: on a sticking joint one run of an aggressive loop may slip luckily
    (pf: 2.4 deg^2 on one run, 4.7-25 on others), and a lucky incumbent then blocks every better candidate.
    `start_mse` should then be the mean of as many runs.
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
                    if key == "kv" and getattr(best, key) == 0.0:     # x f leaves 0 at 0: start it once
                        if f < 1.0:
                            continue
                        val = KV_START_S * max(best.kff, 1.0)
                    cand = best.replace(**{key: val})
                    try:
                        m = mean_mse(tracking_env, cand, trajs, p_lim, rollout, bounds=bounds)
                    except (TuningStopped, SafeStateError) as e:
                        stopped = f"safe_state: {e.reason}"
                        log(f"refine: stopped by a safe state ({e}); keeping the best gains so far")
                        break
                    evals += 1
                    runs = [m]
                    while len(runs) < confirm and m < best_mse * (1 - accept_rel) and spent() is None:
                        try:
                            runs.append(mean_mse(tracking_env, cand, trajs, p_lim, rollout, seed=CONFIRM_SEED * len(runs),
                                                  bounds=bounds))
                        except (TuningStopped, SafeStateError) as e:
                            stopped = f"safe_state: {e.reason}"
                            log(f"refine: stopped by a safe state ({e}); keeping the best gains so far")
                            break
                        evals += 1
                        m = float(np.mean(runs))
                    if stopped is not None:
                        break
                    if len(runs) < confirm and confirm > 1:           # out of budget before it was confirmed
                        continue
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
