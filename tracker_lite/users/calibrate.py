"""The guided calibration procedure, on any env with the FingerEnv API (simulator or rig).

1. Vented rest: both muscles at 0 kPa; after settling, the mean reading is the resting angle
   (or, with an operator's goniometer reading `rest_deg`, it gives the sensor zero offset).
2. For each muscle in turn (flexor, then extensor): ramp the pressure up slowly in equal steps
   to the user's limit, holding each step so the joint is static, stopping early if the angle
   passes the stop limits; at the top, a shrinking pressure dither (never above the top) shakes
   out the braid friction so the top angle is the friction-free static one; ramp back down
   (the gap between the up and down ramps at equal pressure is the hysteresis); vent and rest.
3. A joint with friction (a real finger in a glove) has no single vented rest: it stops anywhere in a
   band whose edges depend on the direction it came from. So every rest used as a reference is a
   *rest band* (`measure_rest_band`): small flexor and extensor pulses, each followed by a vented
   settle and a reading, several times; the band's centre is the rest, its spread the uncertainty.
   The rests before and after each ramp (one pulse pair each) also track a drifting sensor (IMU
   gloves): readings are corrected by the band centre interpolated linearly in time.
4. A closing re-zero exactly as `finetune` re-measures it (`rezero`): the env is reset and the band
   measured again; the offset is re-zeroed only when the evidence says the sensor moved, not the joint: the
   centre moved by more than the two band measurements explain, and both edges of the band moved with it (a
   sensor shift moves the whole band; friction landing elsewhere does not). In the calibration itself nobody
   re-fits the glove, so a shift within what the glove wandered between the rests is no offset either, unless
   the rests show a steady drift (then the offset follows it, as finetune would read it). The record says which. A single vented rest reads one edge of the band:
   with a 12 deg band and no sensor offset at all, that edge is a 6 deg "offset".
The reachable range is [extensor's top angle, flexor's top angle]. Nothing is written here;
`build_profile` turns the record into a `Profile` that `save_profile` validates and writes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .profile import BAND_CROSS_TOL_DEG, MUSCLES, Profile, band_text, now_iso, ordered_band
from ..report.svg import Panel, Series, render


class CalibrationError(RuntimeError):
    """The procedure could not finish (safe state, wrong env, nothing moved); no profile is written.

    `safe_state` is the safe state's tag when one ended it (None for other failures)."""

    def __init__(self, message: str, safe_state: str | None = None):
        super().__init__(message)
        self.safe_state = safe_state


@dataclass(frozen=True)
class Procedure:
    """How the calibration moves: pressure steps, holds and rests (steps are control periods)."""

    p_limit_kpa: float                              # the user's confirmed limit, both muscles
    stop_range_deg: tuple[float, float] = (-30.0, 90.0)   # stop a ramp when the angle passes these
    rest_deg: float | None = None                   # operator's reading of the vented rest angle
    levels: int = 16                                # pressure steps 0 .. limit, 0 included
    hold_steps: int = 6                             # periods held at each step (0.6 s at 10 Hz)
    settle_steps: int = 30                          # vented periods before a rest is read
    rest_samples: int = 10                          # readings averaged for a rest
    dither_cycles: int = 8                          # top dither: p_top - A_k then p_top, A_k = 0.3 p_top 0.6^k
    band: "Band | None" = None                      # rest-band measurement [default: Band()]

    def check(self) -> None:
        if not (np.isfinite(self.p_limit_kpa) and self.p_limit_kpa > 0):
            raise ValueError(f"p_limit_kpa={self.p_limit_kpa!r}: must be finite and > 0 kPa")
        lo, hi = self.stop_range_deg
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"stop_range_deg={self.stop_range_deg!r}: must be finite with lo < hi")
        if self.levels < 3 or self.hold_steps < 2 or self.settle_steps < 1 or self.rest_samples < 1:
            raise ValueError("levels >= 3, hold_steps >= 2, settle_steps >= 1 and rest_samples >= 1 are needed")


@dataclass(frozen=True)
class Band:
    """How a rest band is measured: `cycles` x (flexor pulse, vented settle, read; extensor pulse, settle, read)."""

    cycles: int = 3                  # pulse pairs for a reference rest (the ramps' rests use one pair)
    pulse_fraction: float = 0.5      # pulse pressure: this fraction of the user's limit ...
    pulse_max_kpa: float = 150.0     # ... but at most this: enough to leave the band, far from the range's edges
    pulse_steps: int = 4             # periods the pulse is held
    settle_steps: int = 12           # vented periods before the reading
    samples: int = 8                 # readings averaged per side (short: a drifting glove drifts less)
    min_leave_deg: float = 2.0       # a pulse that moved the joint less than this (toward its side) may not have
                                     # left the band

    def pulse_kpa(self, p_limit_kpa: float) -> float:
        return float(min(self.pulse_fraction * p_limit_kpa, self.pulse_max_kpa))


WIDE_BAND_DEG = 2.0                  # a rest band wider than this: the summary recommends --rest-deg
MIN_REZERO_DEG = 0.5                 # a smaller shift is never re-zeroed: a glove drifts this much over one measurement


class _Runner:
    """Steps the env, keeps the clock and the drift estimate, aborts on a safe state."""

    def __init__(self, env, proc: Procedure, log: Callable[[str], None], trace: list | None = None):
        if int(env.n_joints) != 1 or int(env.n_muscles) != 2:
            raise CalibrationError(f"calibration needs one joint and two muscles (flexor, extensor); the env has "
                                   f"{env.n_joints} joint(s) and {env.n_muscles} muscle(s)")
        self.env, self.proc, self.log = env, proc, log
        self.period = float(getattr(env, "period_s", 0.1))
        self.t = 0.0
        self.rests: list[dict] = []          # {"t_s", "reading_deg", "std_deg"}
        self.rest_ref = 0.0
        self.trace = trace                   # every step [t_s, flexor_kpa, extensor_kpa, obs...], if kept

    def reset(self) -> None:
        obs, info = self.env.reset()
        self.t = float(info.get("t_s", 0.0))
        self.obs = np.asarray(obs, np.float64)

    def step(self, flexor_kpa: float, extensor_kpa: float) -> tuple[float, float, np.ndarray]:
        """Hold the pressures one period; return (t_s, angle reading, measured pressures)."""
        obs, _, _, truncated, info = self.env.step(np.array([flexor_kpa, extensor_kpa]))
        if truncated:
            why = info.get("safe_state_message") or info.get("safe_state") or "the env ended the episode"
            raise CalibrationError(f"calibration stopped: {why}. The muscles are vented; no profile was written",
                                   info.get("safe_state") or "truncated")
        self.t = float(info["t_s"]) if "t_s" in info else self.t + self.period
        obs = np.asarray(obs, np.float64)
        if self.trace is not None:
            self.trace.append([self.t, float(flexor_kpa), float(extensor_kpa), *map(float, obs)])
        if not np.all(np.isfinite(obs)):
            raise CalibrationError(f"non-finite observation {obs}; no profile was written")
        self.obs = obs
        return self.t, float(obs[0]), obs[2:4]

    def bias(self, t: float | None = None) -> float:
        """Sensor offset (reading - calibration-frame angle) at time t, from the rests so far."""
        if not self.rests:
            return 0.0
        ts = [r["t_s"] for r in self.rests]
        off = [r["reading_deg"] - self.rest_ref for r in self.rests]
        return float(off[-1] if t is None else np.interp(t, ts, off))

    def read_vented(self, settle: int, samples: int) -> tuple[float, float, float]:
        """Vent `settle` periods, then average `samples` readings: (t_s, mean reading, std)."""
        for _ in range(settle):
            self.step(0.0, 0.0)
        got = [self.step(0.0, 0.0) for _ in range(samples)]
        y = np.array([g[1] for g in got])
        return float(np.mean([g[0] for g in got])), float(y.mean()), float(y.std())

    def band_rest(self, cycles: int) -> dict:
        """Measure the rest band (`measure_rest_band`) and record its centre as a rest (drift reference)."""
        band = measure_rest_band(self, self.proc.p_limit_kpa, self.proc.band or Band(), cycles)
        rec = {"t_s": band["t_s"], "reading_deg": band["center_deg"], "std_deg": band["uncertainty_deg"],
               "band_deg": [band["lower_deg"], band["upper_deg"]], "noise_deg": band["noise_deg"]}
        self.rests.append(rec)
        return band

    def rest(self) -> dict:
        """Vent, settle, average `rest_samples` readings; record and return the rest."""
        p = self.proc
        for _ in range(p.settle_steps):
            self.step(0.0, 0.0)
        samples = [self.step(0.0, 0.0) for _ in range(p.rest_samples)]
        reading = np.array([s[1] for s in samples])
        rec = {"t_s": float(np.mean([s[0] for s in samples])), "reading_deg": float(reading.mean()),
               "std_deg": float(reading.std())}
        if not self.rests:
            self.rest_ref = float(p.rest_deg) if p.rest_deg is not None else rec["reading_deg"]
        self.rests.append(rec)
        return rec


def _hold(run: _Runner, i: int, p: float, steps: int, last: int = 2) -> list[tuple[float, float, float]]:
    """Hold muscle i at p (the other vented); return the last `last` (t, reading, pressure_i)."""
    cmd = [0.0, 0.0]
    cmd[i] = p
    out = [run.step(*cmd) for _ in range(steps)]
    return [(t, y, float(pr[i])) for t, y, pr in out[-last:]]


def _past_limit(i: int, angle: float, stop: tuple[float, float]) -> bool:
    return angle >= stop[1] if i == 0 else angle <= stop[0]


def _ramp(run: _Runner, i: int) -> dict:
    """Ramp muscle i up (stopping at the angle limits), dither at the top, ramp down; raw readings."""
    proc = run.proc
    grid = np.linspace(0.0, proc.p_limit_kpa, proc.levels)           # (L,) kPa
    up, top_index, stopped = [], len(grid) - 1, False
    for k, p in enumerate(grid):
        samples = _hold(run, i, float(p), proc.hold_steps)
        up.append((float(p), samples))
        if any(_past_limit(i, y - run.bias(), proc.stop_range_deg) for _, y, _ in samples):
            if k == 0:
                raise CalibrationError(f"the {MUSCLES[i]}'s vented angle is already past the stop limit "
                                       f"{proc.stop_range_deg}: check the sensor and the stop limits")
            top_index, stopped = k - 1, True
            up.pop()
            run.log(f"  {MUSCLES[i]}: angle limit reached at {p:.0f} kPa; its limit becomes {grid[k - 1]:.0f} kPa")
            break
    p_top = float(grid[top_index])
    amp = 0.3 * p_top
    for _ in range(proc.dither_cycles):
        _hold(run, i, max(0.0, p_top - amp), 3)
        _hold(run, i, p_top, 4)
        amp *= 0.6
    top = _hold(run, i, p_top, 5, last=3)
    down = [(float(p), _hold(run, i, float(p), proc.hold_steps)) for p in grid[:top_index + 1][::-1]]
    return {"muscle": MUSCLES[i], "p_top": p_top, "stopped": stopped, "up": up, "top": top, "down": down}


def _branch(run: _Runner, rows) -> dict:
    """Drift-corrected static map of one ramp direction: command, measured pressure, angle per step."""
    cmd = [p for p, _ in rows]
    pres = [float(np.mean([s[2] for s in smp])) for _, smp in rows]
    ang = [float(np.mean([y - run.bias(t) for t, y, _ in smp])) for _, smp in rows]
    return {"command_kpa": cmd, "pressure_kpa": pres, "angle_deg": ang}


def _hysteresis(up: dict, down: dict) -> float:
    """Widest |down - up| angle gap at equal commanded pressure."""
    u = dict(zip(up["command_kpa"], up["angle_deg"]))
    gaps = [abs(a - u[p]) for p, a in zip(down["command_kpa"], down["angle_deg"]) if p in u]
    return float(max(gaps)) if gaps else 0.0


def planned_steps(proc: Procedure) -> int:
    """Control periods the whole procedure takes when no ramp stops early (an upper bound)."""
    b = proc.band or Band()
    pair = 2 * (b.pulse_steps + b.settle_steps + b.samples)
    ramp = 2 * proc.levels * proc.hold_steps + 7 * proc.dither_cycles + 5
    # first rest, the opening and closing bands, and per muscle its ramp and one pulse pair
    return proc.settle_steps + proc.rest_samples + 2 * b.cycles * pair + 2 * (ramp + pair)


def run_procedure(env, proc: Procedure, log: Callable[[str], None] = lambda m: None,
                  trace: list | None = None) -> dict:
    """Run the whole procedure on `env` (reset first); return the measurement record (calibration frame).

    With `trace`, every step is appended to it ([t_s, flexor_kpa, extensor_kpa, obs...]): what a stopped
    calibration collected."""
    proc.check()
    band_proc = proc.band or Band()
    run = _Runner(env, proc, log, trace)
    run.reset()
    r0 = run.rest()                                    # the operator's goniometer moment (rest_deg)
    run.rests.pop()                                    # the drift reference is the band centre, not one side
    offset0 = r0["reading_deg"] - float(proc.rest_deg) if proc.rest_deg is not None else 0.0
    log(f"vented rest: reading {r0['reading_deg']:.2f} deg (noise {r0['std_deg']:.2f} deg)")
    b0 = run.band_rest(band_proc.cycles)
    run.rest_ref = b0["center_deg"] - offset0          # the rest angle in the calibration frame
    log(f"rest band from both sides ({band_proc.cycles} x flexor and extensor pulses of {b0['pulse_kpa']:g} kPa): "
        f"{band_text(b0['lower_deg'], b0['upper_deg'])}, centre {b0['center_deg']:.2f} "
        f"+/- {b0['uncertainty_deg']:.2f} deg")
    raw = []
    for i in (0, 1):
        log(f"ramping the {MUSCLES[i]} to {proc.p_limit_kpa:g} kPa ...")
        raw.append(_ramp(run, i))
        r = run.band_rest(1)
        log(f"  rest band again: {band_text(r['lower_deg'], r['upper_deg'])}, centre {r['center_deg']:.2f} deg")
    ramps = []
    for rec in raw:                                    # corrected only now: needs the rest after the ramp
        up, down = _branch(run, rec["up"]), _branch(run, rec["down"])
        top = float(np.mean([y - run.bias(t) for t, y, _ in rec["top"]]))
        ramps.append({"muscle": rec["muscle"], "top_command_kpa": rec["p_top"], "top_angle_deg": top,
                      "stopped_at_limit": rec["stopped"], "hysteresis_deg": _hysteresis(up, down),
                      "up": up, "down": down})
    start = {"rest_angle_deg": run.rest_ref, "zero_offset_deg": offset0, "rest_band": _band_record(b0, offset0),
             "p_limit": proc.p_limit_kpa}
    t_end = run.t                                      # the session's clock; the closing runner's restarts at its reset
    closing = rezero(env, start, band_proc, trace,
                     session=lambda dt, y: session_wander(run.rests, t_end + dt, y))
    log(f"closing rest band after a reset (as finetune re-measures it): {closing['message']}")
    band = _band_record(b0, offset0)
    return {"rest_angle_deg": run.rest_ref, "zero_offset_deg": closing["zero_offset_deg"], "closing_rest": closing,
            "offset_after_ramps_deg": run.bias(),
            "rest_reference": "operator" if proc.rest_deg is not None else "sensor frame at the first vented rest",
            "first_rest": r0, "rest_band_deg": band["band_deg"], "rest_uncertainty_deg": band["uncertainty_deg"],
            "rests": run.rests, "drift_deg": run.rests[-1]["reading_deg"] - run.rests[0]["reading_deg"],
            "stop_range_deg": list(proc.stop_range_deg), "ramps": ramps, "period_s": run.period,
            "procedure": {"levels": proc.levels, "hold_steps": proc.hold_steps, "settle_steps": proc.settle_steps,
                          "rest_samples": proc.rest_samples, "dither_cycles": proc.dither_cycles,
                          "p_limit_kpa": proc.p_limit_kpa, "band": vars(band_proc)}}


def _band_record(band: dict, offset: float) -> dict:
    """A measured band in the calibration frame (readings - offset) with its uncertainty."""
    return {"band_deg": [band["lower_deg"] - offset, band["upper_deg"] - offset],
            "uncertainty_deg": band["uncertainty_deg"]}


def measure_rest_band(run: "_Runner", p_limit_kpa: float, band: Band, cycles: int | None = None) -> dict:
    """Approach the vented rest from both sides `cycles` times; the band's edges, centre and uncertainty (readings).

    Each side's reading is the mean of `samples` vented readings after a pulse of that muscle; a side's value is the
    mean over cycles. The centre's uncertainty is its standard error from the cycle-to-cycle spread of each side
    (with one cycle: from the reading noise alone)."""
    n = int(band.cycles if cycles is None else cycles)
    if n < 1:
        raise ValueError(f"rest band: cycles={n}, need at least 1")
    pulse = band.pulse_kpa(p_limit_kpa)
    sides: dict[int, list] = {0: [], 1: []}
    noise, times, left = [], [], []
    for _ in range(n):
        for i in (0, 1):
            cmd = [0.0, 0.0]
            cmd[i] = pulse
            before = float(run.obs[0])
            peak = [run.step(*cmd)[1] for _ in range(band.pulse_steps)]
            t, y, sd = run.read_vented(band.settle_steps, band.samples)
            sides[i].append(y)
            noise.append(sd)
            times.append(t)
            reach = max(peak) - before if i == 0 else before - min(peak)
            left.append(reach >= band.min_leave_deg)
    up, lo = np.array(sides[0]), np.array(sides[1])           # (n,) after flexor pulses (from above), extensor
    center = 0.5 * (up.mean() + lo.mean())
    floor = float(np.mean(noise)) / np.sqrt(2 * n * band.samples)
    spread = (0.5 * np.sqrt(up.var(ddof=1) / n + lo.var(ddof=1) / n)) if n > 1 else 0.0
    lower, upper = float(lo.mean()), float(up.mean())
    if lower - upper <= BAND_CROSS_TOL_DEG:      # crossed by noise: a band of width 0 (more: swapped muscles, refused)
        lower, upper = ordered_band(lower, upper)
    return {"center_deg": float(center), "lower_deg": lower, "upper_deg": upper, "width_deg": upper - lower, "uncertainty_deg": float(np.hypot(spread, floor)),
            "upper_readings_deg": up.tolist(), "lower_readings_deg": lo.tolist(), "t_s": float(np.mean(times)),
            "pulse_kpa": pulse, "cycles": n, "pulses_left_band": bool(all(left)),
            "noise_deg": float(np.sqrt(np.mean(np.square(noise))))}     # the vented readings' noise (RMS of the sides' std)


def session_wander(rests: list[dict], t_close: float, y_close: float) -> dict:
    """How far the glove wandered during one calibration, and whether it drifted steadily.

    `rests` are the drift-tracking band centres ({"t_s", "reading_deg"}); (t_close, y_close) the closing band's.
    Nobody re-fits the glove during a calibration, so a closing shift within the wander the rests saw is no
    evidence that the sensor's zero moved. A steady drift (a line through the rests and the closing band fits
    them to a quarter of the change it makes, a change of 1 deg or more) is a sensor moving: the closing reading
    follows it."""
    ts = np.array([r["t_s"] for r in rests] + [t_close], np.float64)
    ys = np.array([r["reading_deg"] for r in rests] + [y_close], np.float64)
    wander = float(np.max(np.abs(ys[:-1] - ys[0]))) if len(ys) > 1 else 0.0
    steady = False
    if len(ys) >= 3 and np.ptp(ts) > 0:
        slope, icpt = np.polyfit(ts, ys, 1)
        resid = float(np.sqrt(np.mean((ys - (slope * ts + icpt)) ** 2)))
        change = abs(float(slope)) * float(np.ptp(ts))
        steady = change > max(4.0 * resid, 2.0 * MIN_REZERO_DEG)
    return {"wander_deg": wander, "steady": bool(steady)}


def rezero(env, profile, band: Band | None = None, trace: list | None = None,
           session: Callable[[float, float], dict] | None = None) -> dict:
    """Re-measure the zero offset on `env` (raw sensor frame, reset first) from the rest band, as calibrate and
    finetune both do; re-zero only when the band centre moved by more than the two measurements explain.

    `profile` is a Profile (or a dict with rest_angle_deg, zero_offset_deg, p_limit and optionally rest_band:
    {"band_deg", "uncertainty_deg"}). A profile without a recorded band (an older calibration read one vented rest,
    somewhere inside the band) is explained up to half the band now measured. Returns the decided zero_offset_deg,
    the proposed one, the shift, what the band explains, whether it re-zeroed, and a message saying so."""
    get = (lambda k, d=None: profile.get(k, d)) if isinstance(profile, dict) else (lambda k, d=None: getattr(profile, k, d))
    p_limit = float(get("p_limit"))
    b = band or Band()
    proc = Procedure(p_limit_kpa=max(p_limit, 1.0), band=b)
    run = _Runner(env, proc, lambda m: None, trace)
    run.reset()
    t_reset = run.t
    m = measure_rest_band(run, p_limit, b)
    rest, old = float(get("rest_angle_deg")), float(get("zero_offset_deg"))
    seen = session(m["t_s"] - t_reset, m["center_deg"]) if session is not None else {"wander_deg": 0.0, "steady": False}
    wander_deg = 0.0 if seen["steady"] else float(seen["wander_deg"])
    proposed = m["center_deg"] - rest
    shift = proposed - old
    before = get("rest_band") if isinstance(profile, dict) else _profile_band(profile)
    rigid = True
    if before:
        u_old = float(before["uncertainty_deg"])
        explained = max(3.0 * float(np.hypot(u_old, m["uncertainty_deg"])), MIN_REZERO_DEG) + float(wander_deg)
        why = "3 x the two band centres' uncertainty" + (
            f" + the {wander_deg:.2f} deg the glove wandered during the calibration" if wander_deg > 0 else "")
        # a sensor that moved shifts the whole band; a band whose edges moved apart or one way only is the joint
        d_lo = (m["lower_deg"] - old) - float(before["band_deg"][0])
        d_hi = (m["upper_deg"] - old) - float(before["band_deg"][1])
        rigid = d_lo * shift > 0 and d_hi * shift > 0 and min(abs(d_lo), abs(d_hi)) >= 0.5 * abs(shift)
        if not rigid:
            why += f"; its edges moved {d_lo:+.2f} and {d_hi:+.2f} deg, not together: the joint, not the sensor"
    else:
        explained = max(0.5 * m["width_deg"] + 3.0 * m["uncertainty_deg"], MIN_REZERO_DEG)
        why = "half the band (the profile has a one-sided rest)"
    moved = abs(shift) > explained and rigid
    offset = proposed if moved else old
    band_txt = (f"rest band {band_text(m['lower_deg'], m['upper_deg'])}, "
                f"centre {m['center_deg']:.2f} +/- {m['uncertainty_deg']:.2f} deg")
    if moved:
        msg = (f"{band_txt}: the rest moved {shift:+.2f} deg, more than the +/-{explained:.2f} deg the band explains "
               f"({why}); re-zeroed: zero offset {old:+.2f} -> {offset:+.2f} deg")
    elif abs(shift) > explained:
        msg = (f"{band_txt}: the rest moved {shift:+.2f} deg ({why}); zero offset kept at {old:+.2f} deg")
    else:
        msg = (f"{band_txt}: the rest moved {shift:+.2f} deg, within the +/-{explained:.2f} deg the band explains "
               f"({why}); zero offset kept at {old:+.2f} deg")
    if not m["pulses_left_band"]:
        msg += f" (some {m['pulse_kpa']:g} kPa pulses moved the joint less than {b.min_leave_deg:g} deg)"
    return {"zero_offset_deg": float(offset), "proposed_offset_deg": float(proposed), "shift_deg": float(shift),
            "explained_deg": float(explained), "rezeroed": bool(moved), "edges_moved_together": bool(rigid),
            "session": seen,
            "message": msg,
            "reading_deg": m["center_deg"], "std_deg": m["uncertainty_deg"], "t_s": m["t_s"],
            "rest_band": _band_record(m, offset), "band": m}


def _profile_band(profile) -> dict | None:
    if getattr(profile, "rest_band_deg", None) is None:
        return None
    return {"band_deg": list(profile.rest_band_deg), "uncertainty_deg": float(profile.rest_uncertainty_deg)}


def build_profile(user: str, record: dict, rig: dict, device_ceiling_kpa: float) -> Profile:
    """A Profile from `run_procedure`'s record (not yet validated or saved)."""
    flex, ext = record["ramps"]
    return Profile(
        user=user, created_at=now_iso(), updated_at=now_iso(), rig=dict(rig),
        rest_angle_deg=float(record["rest_angle_deg"]), zero_offset_deg=float(record["zero_offset_deg"]),
        reachable_range_deg=[float(ext["top_angle_deg"]), float(flex["top_angle_deg"])],
        p_limit_kpa=[float(flex["top_command_kpa"]), float(ext["top_command_kpa"])],
        device_ceiling_kpa=float(device_ceiling_kpa),
        hysteresis_deg=[float(flex["hysteresis_deg"]), float(ext["hysteresis_deg"])],
        rest_band_deg=[float(x) for x in record["rest_band_deg"]],
        rest_uncertainty_deg=float(record["rest_uncertainty_deg"]),
        measured={k: record[k] for k in ("rest_reference", "first_rest", "rests", "drift_deg", "stop_range_deg",
                                         "ramps", "period_s", "procedure", "closing_rest", "offset_after_ramps_deg")})


def measure_zero_offset(env, rest_angle_deg: float, settle_steps: int = 30, samples: int = 20) -> dict:
    """A short vented rest on `env` (reset first): the new zero offset = mean reading - the profile's rest angle."""
    proc = Procedure(p_limit_kpa=1.0, settle_steps=settle_steps, rest_samples=samples)
    run = _Runner(env, proc, lambda m: None)
    run.reset()
    rec = run.rest()
    return {"zero_offset_deg": rec["reading_deg"] - float(rest_angle_deg), "reading_deg": rec["reading_deg"],
            "std_deg": rec["std_deg"], "t_s": rec["t_s"]}


def _shown(key: str, value) -> bool:
    """A rig field worth printing: not the kind (said already), not empty, not the no-re-fitting -1."""
    return key != "kind" and value is not None and not (key == "reattach_seed" and value == -1)


def summary_lines(profile: Profile) -> list[str]:
    """Human-readable summary of a profile."""
    lo, hi = profile.reachable_range_deg
    m = profile.measured
    lines = [f"user {profile.user}: calibrated {profile.created_at} on {profile.rig.get('kind')} "
             f"({', '.join(f'{k}={v}' for k, v in sorted(profile.rig.items()) if _shown(k, v))})",
             f"  resting angle        {profile.rest_angle_deg:7.2f} deg ({m.get('rest_reference', '?')})",
             *offset_lines(profile),
             f"  reachable range      {lo:7.2f} .. {hi:.2f} deg under actuation",
             f"  pressure limit       flexor {profile.p_limit_kpa[0]:g} kPa, extensor {profile.p_limit_kpa[1]:g} kPa "
             f"(device ceiling {profile.device_ceiling_kpa:g} kPa)",
             f"  hysteresis (widest)  flexor {profile.hysteresis_deg[0]:.2f} deg, extensor {profile.hysteresis_deg[1]:.2f} deg"]
    for r in m.get("ramps", []):
        if r.get("stopped_at_limit"):
            lines.append(f"  {r['muscle']} ramp stopped at the angle limit ({r['top_command_kpa']:g} kPa)")
    return lines


def offset_lines(profile: Profile) -> list[str]:
    """How sure the zero offset is: the rest band, the centre's uncertainty, and --rest-deg advice for a wide band."""
    m = profile.measured
    drift = m.get("drift_deg", float("nan"))
    if profile.rest_band_deg is None:
        return [f"  sensor zero offset   {profile.zero_offset_deg:7.2f} deg (one vented rest after a reset; drift over "
                f"the calibration {drift:.2f} deg; no rest band measured: recalibrate to know how sure it is)"]
    lo, hi = ordered_band(*profile.rest_band_deg)
    u = float(profile.rest_uncertainty_deg)
    operator = m.get("rest_reference") == "operator"
    lines = [f"  sensor zero offset   {profile.zero_offset_deg:7.2f} deg ("
             + ("from the operator's --rest-deg" if operator else "the sensor's frame at the first vented rest")
             + f"; {m.get('closing_rest', {}).get('rezeroed') and 're-zeroed at the closing rest' or 'confirmed by the closing rest band'})",
             f"  vented rest band     {lo:7.2f} .. {hi:.2f} deg (width {hi - lo:.2f} deg, from both sides); its centre "
             f"+/- {u:.2f} deg: a later re-zero (finetune) is that sure; drift over the calibration {drift:.2f} deg"]
    if hi - lo > WIDE_BAND_DEG and not operator:
        lines.append(f"  the joint sticks: its vented rest depends on the approach by {hi - lo:.1f} deg. The frame is the "
                     "sensor's own; for an anatomical frame, recalibrate with --rest-deg X, a goniometer reading of "
                     "the vented rest")
    return lines


def ramps_svg(profile: Profile) -> str:
    """An SVG of each ramp's static pressure-to-angle map (up and down)."""
    panels = []
    for r in profile.measured.get("ramps", []):
        ser = [Series(f"{r['muscle']} up", np.array(r["up"]["pressure_kpa"]), np.array(r["up"]["angle_deg"])),
               Series(f"{r['muscle']} down", np.array(r["down"]["pressure_kpa"]), np.array(r["down"]["angle_deg"]),
                      dash="4 3")]
        panels.append(Panel(f"{r['muscle']} ramp (hysteresis {r['hysteresis_deg']:.1f} deg, top "
                            f"{r['top_angle_deg']:.1f} deg at {r['top_command_kpa']:g} kPa)", "angle [deg]", ser))
    lo, hi = profile.reachable_range_deg
    return render(panels, f"calibration of {profile.user}", caption=f"reachable range {lo:.1f} .. {hi:.1f} deg; "
                  f"rest {profile.rest_angle_deg:.1f} deg; zero offset {profile.zero_offset_deg:.2f} deg",
                  xlabel="measured pressure [kPa]")
