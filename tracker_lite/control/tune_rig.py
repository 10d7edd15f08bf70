"""PID tuning on a rig: a relay test within the user's limits, then a search bounded by time on the rig.

A person's finger may not be driven into a sustained P-only oscillation, so the relay experiment
(Astrom-Hagglund), whose limit cycle is bounded by the relay amplitude, gives Ku and Tu; the holds
and the relay stay within the user's pressure limit and target range (an experiment that leaves
the range is stopped and redone smaller). A joint that sticks holds still under a small relay: the
relay is then enlarged, within the pressure limit, until the joint cycles (`relay_cycle`). When no
relay gives a usable cycle, step tests up and down identify a first-order-plus-dead-time model and
the SIMC rule gives the start gains instead (`step_model`, method "step-fopdt-simc"); only when no
step within the limit moves the joint does the tuning stop, saying so. The start gains follow from them by `relay_start`; the
coordinate search of tune.py then runs on one short tuning trajectory within the range, bounded
by the time on the rig (device time: steps x period plus the vented settle of each reset), each
candidate stopped if the joint heads out of the range (GuardedPID). A safe state (the env's
SafetyWrapper vents and cuts the episode short) stops the tuning with the best gains found so far;
after the operator's acknowledge, `tune_relay(resume=record)` (`tune-pid --resume`) goes on from them in
what is left of the rig time. A rig never repeats an episode's noise, and on a sticking joint one run of an
aggressive loop may slip luckily: the start and every candidate that beats the incumbent are scored on the
mean of CONFIRM_RUNS runs. The same procedure runs on the simulator and behind the emulator's pty.

Five minutes of rig time afford some twenty evaluations: one pass over six gains, so ki and kv stay near their
starts. On the finger the search on the rig therefore stops 2 x CONFIRM_FIT episodes early; the finger plant is
fitted to everything the rig logged (the holds, the relay or step tests and a few episodes, `plant_fit`) while
the rig waits vented, the offline search (`tune.tune_pid`) runs on the fitted simulator, and its gains and the
rig search's then run alternately on the rig, CONFIRM_FIT times each: the lower mean is kept ("search" in the
record: "plant fit + offline search" or "rig search"), so the rig search's gains are the fallback, never none.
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
from .plant_fit import FIT_EVALS, fit_plant, pick_segments, search_fitted
from .tune import (CONFIRM_SEED, NoLimitCycle, NoStepResponse, RelayTooLarge, Rollout, TuningStopped, fit_fopdt,
                   fitting_of, identify_feedforward, mean_mse, refine, relay_experiment, simc_pid, step_test, zn_classic)


class RigClock:
    """Device time an env has used: steps x period, plus the vented settle of each reset after the first,
    plus `before_s` (what an interrupted tuning this one resumes had used).

    It also logs what the plant fit needs: one segment per reset, {"phase", "y": angle of joint 0 read at the
    reset and after every step (T+1,), "u": the pressures the supervisor applied (T, m)}; `phase` is what the
    tuning was doing (set by the caller: "feedforward", "relay", "step", "search", "confirm"). A step the
    supervisor cut short (a safe state) is not logged."""

    def __init__(self, env, before_s: float = 0.0):
        self.env = env
        self.steps = 0
        self.resets = 0
        self.before_s = float(before_s)
        self.phase = "experiment"
        self.segments: list[dict] = []

    def __getattr__(self, name: str):                 # n_joints, period_s, p_limit_kpa, latched, vent ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def used_s(self) -> float:
        settle = float(getattr(self.env, "settle_s", 0.0) or 0.0)
        return self.before_s + self.steps * float(self.env.period_s) + max(0, self.resets - 1) * settle

    def reset(self, seed=None, options=None):
        self.resets += 1
        obs, info = self.env.reset(seed=seed, options=options)
        self.segments.append({"phase": self.phase, "y": [float(obs[0])], "u": []})
        return obs, info

    def step(self, action):
        self.steps += 1
        obs, reward, terminated, truncated, info = self.env.step(action)
        if not truncated and self.segments:
            applied = info.get("action_applied_kpa", action) if isinstance(info, dict) else action
            self.segments[-1]["u"].append(np.asarray(applied, np.float64).reshape(-1).copy())
            self.segments[-1]["y"].append(float(obs[0]))
        return obs, reward, terminated, truncated, info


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
KP_PER_KFF = 0.65           # the start's kp at most this x the identified kff (relay_start)
CONFIRM_RUNS = 2            # a candidate that beats the incumbent on one run is kept on the mean of this many
CONFIRM_FIT = 3             # rig runs each of the plant-fit gains and the rig search's before one is kept


RELAY_TRIES = 6             # relay tests at most: enlarged x2 while the joint sticks, halved while the cycle is too large
STEP_TESTS = 6              # step tests at most (both directions, each enlarged until the joint breaks away)
STEP_STEPS = 40             # periods a step is held (4 s: several time constants of a finger)
MIN_MOVE_DEG = 2.0          # a step must move the joint this far to identify a model (stiction is not a plant gain)


def relay_cycle(env, setpoint: float, ff: dict, floor: float, p_lim: float, d0: float, max_dev: float,
                log: Callable[[str], None], out_of_time: Callable[[], bool]) -> tuple[dict | None, list[dict]]:
    """Relay tests around `setpoint` until one gives a sustained cycle within `max_dev` deg of it.

    A sticking joint holds still under a small relay: the relay is doubled, up to what the pressure limit
    leaves beside the feedforward (both muscles stay in [0, p_lim]). A cycle that strays too far halves it.
    Once both have been seen, the next relay is their geometric mean, until they are within 30 %.
    Returns the relay result (None if none was found) and every try."""
    u_ff = abs(ff["kff"] * (setpoint - ff["ff_center_deg"]))
    d_max = max(p_lim - floor - u_ff, 0.0)
    d, small, big, tries = min(d0, d_max), None, None, []
    for _ in range(RELAY_TRIES):
        if d <= 0.0 or out_of_time():
            break
        try:
            r = relay_experiment(env, setpoint, ff, floor, p_lim, d, steps=120, skip=40, max_dev_deg=max_dev)
            tries.append({"relay_kpa": d, "result": "cycle"})
            return r, tries
        except RelayTooLarge as e:
            big = d
            tries.append({"relay_kpa": d, "result": "too large"})
            log(f"relay: {e}")
        except NoLimitCycle as e:
            small = d
            tries.append({"relay_kpa": d, "result": "no cycle"})
            log(f"relay: {e}")
        if small is not None and big is not None:
            if big < 1.3 * small:
                break
            d = float(np.sqrt(small * big))
        elif big is not None:
            d = 0.5 * d
        elif d >= d_max:
            break
        else:
            d = min(2.0 * d, d_max)
        log(f"relay: trying {d:.3g} kPa")
    return None, tries


def step_model(env, setpoint: float, ff: dict, floor: float, p_lim: float, d0: float, bounds: tuple[float, float],
               log: Callable[[str], None], out_of_time: Callable[[], bool]) -> dict:
    """A first-order-plus-dead-time model from step tests up and down from the feedforward at `setpoint`.

    Each direction's step is doubled (within the pressure limit) until the joint moves at least MIN_MOVE_DEG
    (breaks away from its stiction) and halved when it leaves `bounds` before it could be read. Gain and time
    constant are the mean over the directions that answered, the dead time the longest. Raises NoStepResponse
    saying what was tried when no direction answered."""
    u_ff = abs(ff["kff"] * (setpoint - ff["ff_center_deg"]))
    d_max = max(p_lim - floor - u_ff, 0.0)
    fits, tried, n = [], [], 0
    for direction in (1.0, -1.0):
        d = min(d0, d_max)
        while n < STEP_TESTS and d > 0.0 and not out_of_time():
            n += 1
            st = step_test(env, setpoint, ff, floor, p_lim, d, direction, steps=STEP_STEPS, bounds=bounds)
            try:
                f = fit_fopdt(st)
                moved = f["move_deg"]
            except NoStepResponse as e:
                f, moved = None, float(np.mean(st["angles_deg"][-3:]) - st["y0_deg"]) if st["angles_deg"] else 0.0
                log(f"step test: {e}")
            tried.append({"du_kpa": st["du_kpa"], "moved_deg": moved, "left_range": st["left_range"]})
            if f is not None and abs(moved) >= MIN_MOVE_DEG:
                fits.append(f)
                log(f"step test {st['du_kpa']:+.3g} kPa: moved {moved:+.2f} deg, K {f['k_deg_per_kpa']:.3g} deg/kPa, "
                    f"tau {f['tau_s']:.2f} s, dead time {f['theta_s']:.2f} s")
                break
            if st["left_range"]:
                d *= 0.5
            elif d >= d_max:
                break
            else:
                d = min(2.0 * d, d_max)
    if not fits:
        seen = ", ".join(f"{t['du_kpa']:+.3g} kPa: {t['moved_deg']:+.2f} deg" for t in tried) or "none: out of rig time"
        raise NoStepResponse(
            f"no step within the pressure limit ({p_lim:g} kPa) moved the joint {MIN_MOVE_DEG:g} deg inside "
            f"{bounds[0]:.1f}..{bounds[1]:.1f} deg (tried {seen}); "
            "a PID cannot hold this joint as calibrated: re-run `tracker-lite calibrate` (range, limit), check the "
            "muscles and straps, or allow more --minutes")
    return {"k_deg_per_kpa": float(np.mean([f["k_deg_per_kpa"] for f in fits])),
            "tau_s": float(np.mean([f["tau_s"] for f in fits])), "theta_s": float(max(f["theta_s"] for f in fits)),
            "fits": fits, "tests": tried}


def relay_start(ku: float, tu: float, kff: float | None = None) -> dict:
    """Start gains from a relay test: kp = 0.33 Ku, at most KP_PER_KFF x the identified static map `kff`;
    Ti = Tu / 2, Td = Tu / 8.

    Classic ZN (kp = 0.6 Ku) from the relay's Ku oscillates on the manipulator (its describing-function
    Ku is 1.8x the swept one); the refined gains of both simulator presets sit at kp 0.2-0.45 Ku_relay
    with ki / kp near 2 / Tu and kd / kp near Tu / 10, so the search starts there, not from an
    oscillating loop on a person's finger. On a joint that sticks the relay's cycle is held small by the
    stiction (1.2-1.5 deg on pf), so 4 d / (pi a) overstates Ku 2-4x; the static map does not depend on the
    cycle, and the refined kp of both presets' shipped gains is 0.63 and 0.70 x their identified kff.
    """
    kp = 0.33 * ku
    if kff is not None and kff > 0:
        kp = min(kp, KP_PER_KFF * kff)
    return {"kp": kp, "ki": kp / (tu / 2.0), "kd": kp * tu / 8.0}


def resumable(record: dict | None) -> str | None:
    """Why a saved record cannot be resumed by `tune_relay(resume=...)`, or None if it can: a relay tuning that a
    safe state stopped after its experiments (its feedforward and start gains are in it)."""
    if record is None:
        return "no gains file"
    if record.get("method") not in ("relay", "step-fopdt-simc"):
        return "its gains were not tuned by the relay procedure"
    if record.get("complete", True):
        return "that tuning ended (it was not stopped by a safe state)"
    if not record.get("feedforward") or not record.get("start_gains"):
        return "it stopped before its experiments were done"
    return None


def tune_relay(cfg, env, rollout: Rollout, rig_s: float = 300.0, log: Callable[[str], None] = print,
               max_evals: int = 400, accept_rel: float = 0.03,
               on_progress: Callable[[dict], None] | None = None, resume: dict | None = None,
               plant_fit: bool = True, fit_evals: int = FIT_EVALS) -> dict:
    """Relay test, then a refinement bounded by `rig_s` seconds of device time, on `env` (rig or simulator).

    `env` should be a SafetyWrapper (it clamps to the user's limit, gates the range, vents on faults).
    Returns the record (as `tune_pid`'s, "method": "relay"); `on_progress(record)` gets it after the
    relay and after every kept candidate, with "complete": False, so a caller can save it at once.
    A safe state before the first gains raises TuningStopped; after it the record keeps the best so far.
    `resume`: such a record (`resumable`): the experiments are not repeated; the search goes on from its best
    gains within what is left of `rig_s` (its rig time counts), so a safe state costs one episode, not the tuning.
    `plant_fit` (finger preset): the search on the rig stops CONFIRM_FIT x 2 episodes early; the finger plant is
    fitted to the logged experiments and episodes with the rig vented (`fit_and_confirm`), the offline search
    runs on the fitted simulator (at most `max_evals` evaluations), and the rig then runs its gains and the
    rig search's alternately, CONFIRM_FIT times each: the lower mean is kept ("search" in the record).
    """
    settle_s = float(getattr(env, "settle_s", 0.0) or 0.0)
    p_lim = float(np.min(np.minimum(np.asarray(env.p_limit_kpa, np.float64), cfg.env.p_limit_kpa)))
    lo, hi = (float(x) for x in getattr(env, "angle_range_deg", (cfg.task.angle_min_deg, cfg.task.angle_max_deg)))
    traj = rig_tuning_trajectory(lo, hi)
    cost = traj.n_steps * float(env.period_s) + settle_s
    fit_on = bool(plant_fit) and cfg.env.preset == "finger"      # the fit knows the finger's participant layer
    search_s = rig_s - (2 * CONFIRM_FIT * cost if fit_on else 0.0)     # the rig time the search on the rig may use
    if resume is not None:
        why = resumable(resume)
        if why is not None:
            raise ValueError(f"cannot resume that tuning: {why}")
        clock = RigClock(env, before_s=float(resume.get("rig_s_used", 0.0)))
        record = dict(resume, rig_budget_s=rig_s, resumed=int(resume.get("resumed", 0)) + 1)
        start = PIDGains.from_dict(resume["gains"])
        log(f"resuming the search from the best gains so far ({clock.used_s:.0f} s of {rig_s:.0f} s on the rig used)")
    else:
        clock, record, start = _experiments(cfg, env, rig_s, log, p_lim, lo, hi, settle_s, traj)
    clock.phase = "search"

    def progress(gains: PIDGains, mse: float) -> None:
        record.update(gains=gains.to_dict(), tuning_mse=mse, rig_s_used=round(clock.used_s, 1))
        if on_progress is not None:
            on_progress(dict(record))

    def runs(g: PIDGains, n: int = CONFIRM_RUNS, first: int = 0) -> float:
        """The mean tuning MSE of `n` runs of `g` (fewer when the rig time runs out; inf if it left the range)."""
        vals = []
        while len(vals) < n and clock.used_s + cost <= search_s:
            vals.append(mean_mse(tracking, g, [traj], p_lim, rollout, seed=CONFIRM_SEED * (first + len(vals)),
                                 bounds=bounds))
            if not np.isfinite(vals[-1]):
                break
        return float(np.mean(vals)) if vals else float("nan")

    if on_progress is not None:
        on_progress(dict(record))
    bounds = (lo - GUARD_MARGIN_DEG, hi + GUARD_MARGIN_DEG)
    tracking = TrackingEnv(clock, cfg.task)
    start_mse, stopped = None, None
    try:
        if clock.used_s + cost <= search_s:
            start_mse = runs(start)
            if np.isfinite(start_mse):
                progress(start, start_mse)
            else:
                start_mse = float("inf") if not np.isnan(start_mse) else None
        base = start                   # the feedback x1/2, x1/4, x1/8, the best kept: a start that leaves the range,
        for f in (0.5, 0.25, 0.125):   # or rings where the relay's small cycle did not (large commands reshaped by
            if resume is not None or start_mse is None or clock.used_s + cost > search_s:  # the safety wrapper's
                break                  # range gate, more loop delay), is far from where one gain at a time helps;
                                       # half may ring where a quarter does not. A resumed search has done this.
            cand = base.replace(kp=f * base.kp, ki=f * base.ki, kd=f * base.kd)
            m = runs(cand, 1)
            if CONFIRM_RUNS > 1 and np.isfinite(m) and m < start_mse * (1 - accept_rel) and clock.used_s + cost <= search_s:
                m = float(np.mean([m, runs(cand, 1, first=1)]))      # confirmed on a second run, as the search does
            if (m < start_mse * (1 - accept_rel) or not np.isfinite(start_mse)) and not np.isnan(m):
                start, start_mse = cand, m
                log(f"start: feedback x{f:g} (kp {start.kp:.3g}): tuning MSE {m:.2f}")
                if np.isfinite(m):
                    progress(start, m)
    except (TuningStopped, SafeStateError) as e:
        stopped = f"safe_state: {e.reason}"
        log(f"refine: stopped by a safe state ({e}); keeping the best start gains so far")
    if resume is None:
        record["start_gains"] = start.to_dict()
    if stopped is None:
        gains, ref = refine(tracking, start, [traj], p_lim, rollout, float("inf"), log, max_evals, accept_rel,
                            out_of_budget=lambda: clock.used_s + cost > search_s, on_improve=progress, bounds=bounds,
                            start_mse=start_mse if start_mse is not None and np.isfinite(start_mse) else float("inf"),
                            confirm=CONFIRM_RUNS)
    else:
        gains, ref = start, {"mse_before": None, "mse_after": None, "evaluations": 0, "history": [],
                             "stopped_by": stopped}
    complete = not ref["stopped_by"].startswith("safe_state")
    record["search"] = "rig search"
    if fit_on and complete:
        gains, record["plant_fit"] = fit_and_confirm(cfg, clock, tracking, traj, gains, rollout, p_lim, rig_s, cost,
                                                     bounds, log, max_evals, fit_evals)
        record["search"] = record["plant_fit"]["kept"]
    record.update(gains=gains.to_dict(), refine=ref, rig_s_used=round(clock.used_s, 1), complete=complete,
                  made_at=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    return record


PLANT_FIT = "plant fit + offline search"


def fit_and_confirm(cfg, clock: RigClock, tracking, traj: Trajectory, incumbent: PIDGains, rollout: Rollout,
                    p_lim: float, rig_s: float, cost: float, bounds: tuple[float, float],
                    log: Callable[[str], None], max_evals: int, fit_evals: int) -> tuple[PIDGains, dict]:
    """Vent the rig; fit the finger plant to the logged segments; the offline search on the fitted simulator; then
    that search's gains and the `incumbent` alternately on the rig, CONFIRM_FIT runs each (fewer if the rig time
    runs out): the gains with the lower mean tuning MSE, and what was done ("kept": PLANT_FIT or "rig search").
    A safe state during the runs keeps the incumbent; the fit and search cost host time, not rig time."""
    segs = pick_segments(clock.segments)
    if not any(s.get("phase") == "search" for s in segs):
        return incumbent, {"kept": "rig search", "skipped": "no episode on the rig was logged to fit the plant to"}
    vent = getattr(clock.env, "vent", None)         # the rig waits vented (no watchdog) while the host computes
    if vent is not None:
        vent()
    t0 = time.monotonic()
    period = float(clock.period_s)
    fit = fit_plant(segs, period, max_evals=fit_evals, log=log)
    off = search_fitted(cfg, fit["values"], rollout, p_lim, period, max_evals=max_evals)
    cand = PIDGains.from_dict(off["gains"])
    host_s = round(time.monotonic() - t0, 1)
    log(f"offline search on the fitted plant: tuning-set MSE {off['refine']['mse_after'] or float('nan'):.2f} deg^2 in "
        f"{off['refine']['evaluations']} evaluations ({host_s:.0f} s with the fit, on the host; the rig was vented)")
    out = {"fit": fit, "offline": {"gains": off["gains"], "refine": {k: off["refine"][k] for k in
                                                                    ("mse_before", "mse_after", "evaluations")}},
           "host_s": host_s, "incumbent_runs": [], "candidate_runs": [], "kept": "rig search"}
    clock.phase = "confirm"
    try:
        for k in range(CONFIRM_FIT):                 # alternate, so a slow drift of the rig hits both alike
            if clock.used_s + 2 * cost > rig_s:
                break
            out["incumbent_runs"].append(mean_mse(tracking, incumbent, [traj], p_lim, rollout,
                                                  seed=CONFIRM_SEED * (10 + k), bounds=bounds))
            out["candidate_runs"].append(mean_mse(tracking, cand, [traj], p_lim, rollout,
                                                  seed=CONFIRM_SEED * (10 + k), bounds=bounds))
    except (TuningStopped, SafeStateError) as e:
        out["stopped_by"] = f"safe_state: {e.reason}"
        log(f"confirmation: stopped by a safe state ({e}); keeping the rig search's gains")
    n = min(len(out["incumbent_runs"]), len(out["candidate_runs"]))
    inc, new = (float(np.mean(out[k][:n])) if n else float("inf") for k in ("incumbent_runs", "candidate_runs"))
    if n and "stopped_by" not in out and new < inc:
        out["kept"] = PLANT_FIT
    finite = lambda x: float(x) if np.isfinite(x) else None     # noqa: E731 - JSON has no inf
    out["incumbent_runs"], out["candidate_runs"] = ([finite(v) for v in out[k]] for k in ("incumbent_runs",
                                                                                         "candidate_runs"))
    log(f"confirmation on the rig ({n} runs each): rig search {inc:.2f}, plant fit + offline search {new:.2f} deg^2; "
        f"kept the {'plant-fit' if out['kept'] == PLANT_FIT else 'rig search'} gains")
    return (cand if out["kept"] == PLANT_FIT else incumbent), out


def _experiments(cfg, env, rig_s: float, log: Callable[[str], None], p_lim: float, lo: float, hi: float,
                 settle_s: float, traj: Trajectory) -> tuple[RigClock, dict, PIDGains]:
    """The feedforward holds and the relay test (or the step tests): the clock, the record, the start gains."""
    ident_s = (7 * 20 + 20 + 120) * float(env.period_s)
    if rig_s < ident_s:
        raise ValueError(f"{rig_s:g} s on the rig: the holds and the relay test alone take about {ident_s:.0f} s; "
                         "allow more time")
    clock = RigClock(env)
    floor = PIDGains().floor_kpa
    scale = min(1.0, (p_lim - floor) / 140.0)                    # the efforts fit under a low pressure limit
    efforts = tuple(round(u * scale, 1) for u in (0, 60, 120, 0, -60, -120, 0))
    clock.phase = "feedforward"
    ff = identify_feedforward(clock, floor, p_lim, efforts=efforts, hold_steps=20, bounds=(lo, hi))
    log(f"feedforward: kff {ff['kff']:.3g} kPa/deg around {ff['ff_center_deg']:.2f} deg ({clock.used_s:.0f} s on the rig)")
    setpoint = 0.5 * (lo + hi)
    step_cost = 2 * ((STEP_STEPS + 20) * float(env.period_s) + settle_s)     # kept for one step each way
    relay_cost = (20 + 120) * float(env.period_s) + settle_s
    clock.phase = "relay"
    relay, tries = relay_cycle(clock, setpoint, ff, floor, p_lim, 40.0 * scale, 0.25 * (hi - lo), log,
                               out_of_time=lambda: clock.used_s + relay_cost + step_cost > rig_s)
    if relay is not None:
        log(f"relay: Ku {relay['ku_kpa_per_deg']:.3g} kPa/deg, Tu {relay['tu_s']:.3g} s, amplitude "
            f"{relay['amplitude_deg']:.2f} deg with a {relay['relay_kpa']:.3g} kPa relay ({clock.used_s:.0f} s on the rig)")
        method, rule = "relay", zn_classic(relay["ku_kpa_per_deg"], relay["tu_s"])
        st = relay_start(relay["ku_kpa_per_deg"], relay["tu_s"], ff["kff"])
        model = None
    else:
        log(f"relay: no usable limit cycle between {min(t['relay_kpa'] for t in tries):.3g} and "
            f"{max(t['relay_kpa'] for t in tries):.3g} kPa; identifying a first-order-plus-dead-time model by step tests")
        clock.phase = "step"
        model = step_model(clock, setpoint, ff, floor, p_lim, 40.0 * scale, (lo, hi), log,
                           out_of_time=lambda: clock.used_s + (STEP_STEPS + 20) * float(env.period_s) + settle_s > rig_s)
        log(f"step tests: K {model['k_deg_per_kpa']:.3g} deg/kPa, tau {model['tau_s']:.2f} s, dead time "
            f"{model['theta_s']:.2f} s ({clock.used_s:.0f} s on the rig)")
        method = "step-fopdt-simc"
        rule = st = simc_pid(model["k_deg_per_kpa"], model["tau_s"], model["theta_s"], float(env.period_s))
    zn_gains = PIDGains(kp=rule["kp"], ki=rule["ki"], kd=rule["kd"], kff=ff["kff"], ff_center_deg=ff["ff_center_deg"],
                        floor_kpa=floor)
    start = zn_gains.replace(kff=KFF_START * ff["kff"], floor_kpa=FLOOR_START * p_lim, **st)
    record = {"gains": start.to_dict(), "zn_gains": zn_gains.to_dict(), "start_gains": start.to_dict(),
              "method": method, "rule": "ziegler-nichols" if model is None else "simc", "relay": relay,
              "relay_tries": tries, "step_model": model, "feedforward": ff, "refine": None, "preset": cfg.preset,
              "env": asdict(cfg.env), "fitting": fitting_of(cfg), "tuning_set": [traj.source],
              "rig_budget_s": rig_s, "complete": False, "made_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    return clock, record, start
