"""Is the angle reading believable? Checks the host runs on every observation (R9, row F4).

A sensor can fail without saying so: an IMU or encoder that freezes keeps reporting its last
value (exactly, or with its noise still on it), a loose connector or a wrapped counter jumps, a
stalled sensor task resends an old sample. The range protection trusts the reading, so each of
these must end in the safe state. The checks are held against the joint's calibrated response
(`Response`: the angle per kPa above a dead zone, the hysteresis, the rest and the range, from
the user's profile; else from the simulator's statics; else a generic, cautious one):

- frozen: within `FROZEN_S` of device time (the window), the measured pressures drive the joint's
  static angle by more than `MOVE_DEG` in the calibrated response (a play operator of the
  hysteresis' width, started where the reading was, so a reversal inside the hysteresis moves
  nothing; the last `LAG_PERIODS` left for the joint to follow), while the reading's standard
  deviation over the window stayed at or below `STILL_DEG`. A live joint that moves `MOVE_DEG`
  has a deviation several times that; a frozen reading with noise up to 0.05 deg stays under it.
- noise: a reading calibrated with noise of at least `NOISY_DEG` (an IMU glove's, sample std at the
  vented rests) shows it always, moving or not; over `NOISE_S` its standard deviation at or below
  `STILL_DEG` is a frozen reading, exact or with noise up to 0.05 deg, whatever the pressures did
  (with a slow target the commands move the joint less than the hysteresis for seconds). A
  sensor calibrated quieter (an encoder) has only the command test above;
- jump: the reading moved, in one period, more than the response allows (the span of the static
  angle over the last periods' pressures plus the hysteresis plus `JUMP_SLACK_DEG`; with the
  pressures steady that is a few degrees) and the commands did not push it that way: a sticking
  finger holds while the pressures change, then slips the whole way at once (stick-slip, 30 deg
  and more in one period), so a jump the way the static angle went, by more than `MOVE_DEG` beyond
  what the reading followed, within the last `SLIP_S`, is believed up to the width of the range,
  whatever the response's gain (a generic or calibrated gain is the flattest the joint showed,
  never the steepest). A jump against the pressures, with them steady, or after the reading had
  already followed them, is one no finger makes;
- stale: the reading's time stamp (`info["t_s"]`) did not advance since the previous step.
"""
from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

FROZEN_S = 0.8              # device seconds of readings the frozen check looks at: with the detector's own step, a
                            # reading that stops following the commands is caught within 1 s
MOVE_DEG = 2.0              # the response must move the joint this much in the window to call a still reading frozen
STILL_DEG = 0.1             # sample std (deg) of a still reading: 2 x the largest frozen-sensor noise, 0.05 deg
NOISE_S = 1.2               # device seconds of readings the noise test looks at: 13 readings, so a live one with
                            # 0.5 deg of noise reads as still with a chance of 1e-7 (chi-square, 12 dof)
NOISY_DEG = 0.35            # calibrated reading noise (deg) from which the noise test runs: a 0.5 deg glove's estimate
                            # (users.ranges.reading_noise_deg over 90 vented readings) falls below it about 1 time
                            # in 500; from the first rest's 10 readings alone it was 1 in 6
LAG_PERIODS = 2             # the joint settles within two periods of a pressure change (simulator, ramps)
JUMP_SLACK_DEG = 5.0        # what a period's jump may exceed the response's span and hysteresis by
SLIP_S = 3.0                # device seconds a sticking joint may hold against the pressures before it slips (a
                            # calibration's slow ramp climbs 2 deg of the flattest response in about that)
BAND_SLACK_DEG = 1.0        # added to the hysteresis' half-width: the rest and the gain are known to about that


@dataclass(frozen=True)
class Response:
    """A joint's static response to its two muscles' pressures (flexor raises the angle, extensor lowers it).

    angle = clip(rest + gain * max(0, pf - dead) - extensor_gain * max(0, pe - extensor_dead), lo, hi); the angle
    of a real joint sits within `hysteresis_deg` of it (the ramps up and down differ by that much).
    """

    gain_deg_per_kpa: float                  # the flexor's
    dead_kpa: float
    hysteresis_deg: float
    rest_deg: float
    lo_deg: float = -math.inf
    hi_deg: float = math.inf
    extensor_gain_deg_per_kpa: float = math.nan   # NaN: the flexor's
    extensor_dead_kpa: float = math.nan
    noise_deg: float = math.nan              # the reading's noise (sample std at a vented rest); NaN: not measured

    def angle(self, pf: float, pe: float) -> float:
        """The static angle at these pressures (kPa); relative to an unknown rest (then unclipped) as if it were 0."""
        ge = self.gain_deg_per_kpa if math.isnan(self.extensor_gain_deg_per_kpa) else self.extensor_gain_deg_per_kpa
        de = self.dead_kpa if math.isnan(self.extensor_dead_kpa) else self.extensor_dead_kpa
        move = self.gain_deg_per_kpa * max(0.0, pf - self.dead_kpa) - ge * max(0.0, pe - de)
        if not math.isfinite(self.rest_deg):
            return float(move)
        return float(min(self.hi_deg, max(self.lo_deg, self.rest_deg + move)))


def config_response(env_cfg) -> Response | None:
    """A user's calibrated response from the config's env section (users.ranges.apply_profile puts it there)."""
    e = env_cfg
    if not e.response_gain_deg_per_kpa > 0:
        return None
    noise = float(getattr(e, "response_noise_deg", 0.0))
    return Response(e.response_gain_deg_per_kpa, e.response_dead_kpa, e.response_hysteresis_deg, e.response_rest_deg,
                    extensor_gain_deg_per_kpa=e.response_extensor_gain_deg_per_kpa,
                    extensor_dead_kpa=e.response_extensor_dead_kpa, noise_deg=noise if noise > 0 else math.nan)


# No calibration and no simulator to ask (a rig without a user): the flattest ramps and widest hysteresis the
# simulated participants p1-p3 and pf showed in calibration (0.12 deg/kPa, 60 kPa, 16.5 deg); the rest unknown.
GENERIC = Response(gain_deg_per_kpa=0.1, dead_kpa=60.0, hysteresis_deg=17.0, rest_deg=math.nan)


def fit_ramps(ramps: list[dict], rest_deg: float, hysteresis_deg: float, lo_deg: float, hi_deg: float) -> Response:
    """The response of a calibration's ramps (each {"up"/"down": {"pressure_kpa", "angle_deg"}}, flexor then extensor).

    Per muscle, the dead zone is the highest pressure of the ramp up whose angle is within 1 deg of the rest, the
    gain the smaller of the ramps' slopes between 10 % and 80 % of their excursion (the response must never promise
    more motion than the joint makes).
    """
    gains, deads = [], []
    for i, ramp in enumerate(ramps[:2]):
        sign = 1.0 if i == 0 else -1.0
        up_p = np.asarray(ramp["up"]["pressure_kpa"], float)
        up_a = sign * (np.asarray(ramp["up"]["angle_deg"], float) - rest_deg)          # (levels,) motion away
        near = up_p[np.abs(up_a) <= 1.0]
        deads.append(float(near.max()) if near.size else 0.0)
        slopes = [_slope(np.asarray(ramp[side]["pressure_kpa"], float),
                         sign * (np.asarray(ramp[side]["angle_deg"], float) - rest_deg)) for side in ("up", "down")]
        slopes = [x for x in slopes if x is not None]
        if slopes:
            gains.append(max(0.0, float(min(slopes))))
    if len(gains) < 2:
        return Response(GENERIC.gain_deg_per_kpa, GENERIC.dead_kpa, max(GENERIC.hysteresis_deg, hysteresis_deg),
                        rest_deg, lo_deg, hi_deg, GENERIC.gain_deg_per_kpa, GENERIC.dead_kpa)
    return Response(gains[0], deads[0], float(hysteresis_deg), float(rest_deg), float(lo_deg), float(hi_deg),
                    gains[1], deads[1])


def _slope(p: np.ndarray, a: np.ndarray) -> float | None:
    """deg/kPa of a ramp between where its motion `a` first reaches 10 % and 80 % of its largest (interpolated)."""
    order = np.argsort(p)
    p, a = p[order], np.maximum.accumulate(a[order])              # motion so far, as the pressure rises
    top = float(a[-1])
    if top <= 2.0 or np.any(np.diff(p) <= 0):
        return None
    lo, hi = np.interp([0.1 * top, 0.8 * top], a, p)               # a is non-decreasing: its inverse
    return None if hi <= lo else 0.7 * top / float(hi - lo)


def sim_response(sim, p_limit_kpa: float, hysteresis_deg: float = GENERIC.hysteresis_deg,
                 noise_deg: float = math.nan) -> Response:
    """The response of a simulator (`MuscleSim.equilibrium`) from its statics, ramps of 61 levels each way; its
    reading's noise `noise_deg` (the sensors', envs/safety.sim_noise_deg) as given."""
    levels = np.linspace(0.0, p_limit_kpa, 61)
    rest = math.degrees(sim.equilibrium(0.0, 0.0))
    ramps = []
    for i in (0, 1):
        angles = [math.degrees(sim.equilibrium(p * 1e3 if i == 0 else 0.0, p * 1e3 if i == 1 else 0.0))
                  for p in levels]
        side = {"pressure_kpa": list(levels), "angle_deg": angles}
        ramps.append({"up": side, "down": side})
    top = math.degrees(sim.equilibrium(p_limit_kpa * 1e3, 0.0))
    bottom = math.degrees(sim.equilibrium(0.0, p_limit_kpa * 1e3))
    return dataclasses.replace(fit_ramps(ramps, rest, hysteresis_deg, bottom, top), noise_deg=float(noise_deg))


class SensorCheck:
    """Feed every observation [angle (n), velocity (n), pressure (m)] with its time stamp."""

    def __init__(self, n: int, m: int, period_s: float = 0.1, response: Response | None = None,
                 range_deg: tuple[float, float] = (-math.inf, math.inf)):
        self.n, self.m = n, m
        self.window = max(2, int(round(FROZEN_S / float(period_s))))             # periods
        r = GENERIC if response is None else response
        lo, hi = max(r.lo_deg, range_deg[0]), min(r.hi_deg, range_deg[1])        # it cannot move past the range
        self.response = dataclasses.replace(r, lo_deg=lo, hi_deg=hi)
        self._angles: deque = deque(maxlen=self.window + 1)       # (n,) each
        self._static: deque = deque(maxlen=self.window + 1)       # the response's angle at each reading's pressures
        self._noisy: deque = deque(maxlen=max(2, int(round(NOISE_S / float(period_s)))) + 1)   # (n,) readings
        self._pushed: deque = deque(maxlen=max(2, int(round(SLIP_S / float(period_s)))) + 1)   # (static, reading)
        self._t: float | None = None

    def reset(self, obs: np.ndarray, t_s: float | None = None) -> None:
        self._angles.clear()
        self._static.clear()
        self._pushed.clear()
        self._noisy.clear()
        self._t = None
        self._push(obs, t_s)

    def _push(self, obs: np.ndarray, t_s: float | None) -> None:
        p = obs[2 * self.n:]                                       # (m,)
        self._angles.append(np.array(obs[:self.n], dtype=np.float64))
        self._static.append(self.response.angle(float(p[0]), float(p[1]) if self.m >= 2 else 0.0))
        self._pushed.append((self._static[-1], float(self._angles[-1][0])))
        self._noisy.append(self._angles[-1])
        self._t = None if t_s is None else float(t_s)

    def _band(self) -> float:
        return 0.5 * self.response.hysteresis_deg + BAND_SLACK_DEG

    def jump_limit_deg(self, static_now: float) -> float:
        """The most the reading may move in one period: the response's span over the last periods' pressures and
        this one's (`static_now`), its hysteresis, the slack."""
        recent = list(self._static)[-(LAG_PERIODS + 1):] + [static_now]
        return float(max(recent) - min(recent)) + self.response.hysteresis_deg + JUMP_SLACK_DEG

    def slip_allowed(self, step_deg: float, static_now: float) -> bool:
        """Whether a one-period move of `step_deg` can be a sticking joint slipping: over the last SLIP_S the static
        angle went that way by more than MOVE_DEG beyond what the reading followed of it (motion the joint owes:
        from some earlier reading to `static_now`, less the reading's own move that way since), and the move is
        no wider than the range the joint can reach."""
        sign = 1.0 if step_deg > 0 else -1.0
        last = float(self._angles[-1][0])
        owed = max(sign * (static_now - s_k) - max(0.0, sign * (last - y_k)) for s_k, y_k in self._pushed)
        width = self.response.hi_deg - self.response.lo_deg
        return owed > MOVE_DEG and not abs(step_deg) > width

    def quiet_deg(self) -> float | None:
        """The largest per-joint std of the last NOISE_S of readings, when the calibrated noise is at least NOISY_DEG
        and that much has been read; else None (no noise test)."""
        if not self.response.noise_deg >= NOISY_DEG or len(self._noisy) < self._noisy.maxlen:
            return None
        return float(np.stack(list(self._noisy)).std(axis=0).max())

    def driven_motion_deg(self) -> float:
        """How far the window's pressures must have moved the joint (0 when hysteresis can explain standing still).

        A play operator of half-width `_band()` around the static angle, started at the first reading (or, if the
        rest is unknown, at whichever place in the band moves least), run over the static angles up to
        LAG_PERIODS before the last reading; returns its largest excursion from the start. The static angles are
        the median of three (the pressure sensors' noise times the gain is not motion). Where the first reading
        lies outside the band the response misplaces the joint (co-contraction, a stop): only its changes are
        trusted, the operator started in the middle of the band.
        """
        raw = list(self._static)[:len(self._static) - LAG_PERIODS]
        if len(raw) < 2:
            return 0.0
        static = [float(np.median(raw[max(0, i - 1):i + 2])) for i in range(len(raw))]
        w = self._band()
        first = float(self._angles[0][0])
        if math.isfinite(self.response.rest_deg):
            if abs(first - static[0]) > w:      # the response misplaces the joint here (co-contraction, a stop):
                static = [u + first - static[0] for u in static]   # trust its changes only, from mid-band
            starts = [min(static[0] + w, max(static[0] - w, first))]
        else:
            starts = list(static[0] + np.linspace(-w, w, 9))
        best = math.inf
        for y0 in starts:
            y, far = y0, 0.0
            for u in static[1:]:
                y = min(u + w, max(u - w, y))
                far = max(far, abs(y - y0))
            best = min(best, far)
        return best

    def check(self, obs: np.ndarray, t_s: float | None = None) -> tuple[str, str] | None:
        """(reason, message) if the new reading is implausible, else None; then remembers it."""
        angle = np.asarray(obs[:self.n], dtype=np.float64)        # (n,)
        if t_s is not None and self._t is not None and not float(t_s) > self._t:
            return ("sensor_stale", f"the sensor reading stopped updating: its time stamp stayed at "
                                    f"{self._t:.3f} s; check the sensor and its cable")
        if self._angles:
            p = obs[2 * self.n:]
            moved = angle - self._angles[-1]                           # (n,)
            k = int(np.argmax(np.abs(moved)))
            jump = float(abs(moved[k]))
            now = self.response.angle(float(p[0]), float(p[1]) if self.m >= 2 else 0.0)
            limit = self.jump_limit_deg(now)
            if jump > limit and not (self.n == 1 and self.slip_allowed(float(moved[k]), now)):
                return ("sensor_jump", f"the angle jumped {jump:.1f} deg in one period ({self._angles[-1]} -> "
                                       f"{angle} deg), more than the {limit:.1f} deg the calibrated response "
                                       f"allows at these pressures, and not the way they pushed it; check the "
                                       f"angle sensor")
        self._push(obs, t_s)
        quiet = self.quiet_deg()
        if quiet is not None and quiet <= STILL_DEG:
            return ("sensor_frozen", f"the angle sensor looks frozen at {angle} deg: over {len(self._noisy) - 1} "
                                     f"periods its reading varied {quiet:.3f} deg (std), where it was calibrated "
                                     f"with {self.response.noise_deg:.2f} deg of noise; check the angle sensor")
        if len(self._angles) <= self.window:
            return None
        readings = np.stack(list(self._angles))                         # (window+1, n)
        still = float(readings.std(axis=0).max())
        if still > STILL_DEG:
            return None
        moved = self.driven_motion_deg()
        if moved > MOVE_DEG:
            return ("sensor_frozen", f"the angle sensor looks frozen at {angle} deg: over {self.window} periods the "
                                     f"pressures should have moved the joint {moved:.1f} deg (the calibrated "
                                     f"response) but the reading moved {still:.3f} deg (std); check the angle sensor")
        return None
