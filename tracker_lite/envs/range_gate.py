"""A range-of-motion gate that brakes: near an edge of the safe range, take the pushing muscle down and the antagonist up.

Flexor (muscle 0) raises the angle, extensor (muscle 1) lowers it. From the measured angle and angular
velocity, the gate predicts where the joint would stop if braking began only after the plant's lag (valve
delay, the muscle's exhaust and fill, the sensor's latency, the pressure rate limit):

    stop = angle + v * lag + v^2 / (2 * decel)        (for v heading to that edge; v = 0 otherwise)

and compares it with the edge pulled in by `margin_deg`. With `room` = (edge - margin) - stop:
- the pressure difference toward the edge (pushing muscle - antagonist) may rise above the measured one
  by at most `kpa_per_deg` x room: a change of difference moves a finger about 0.1-0.15 deg per kPa
  (with overshoot), so one full-pressure step must not carry it to the edge within a period (a single
  270 kPa extensor command swings a finger 20 deg in 0.1 s), while holding a pressure that keeps the
  joint where it is stays allowed (tracking a target near the edge needs it); each step then covers
  at most ~0.7 of the room left, so a run of such steps converges a margin inside;
- room < ramp_deg (and the joint not moving away from that edge): with s = room / ramp_deg, the pushing
  muscle is also scaled by s and the antagonist raised to at least (1 - s) x brake;
- room <= 0: the pushing muscle is vented (0 kPa) and the antagonist driven to the brake pressure.
So a joint swinging fast at an edge is braked early, one creeping up to it is held a margin inside, and
a command pointing away from the edge is never touched. The hard trip (SafetyWrapper) stays the last line
of defence; this gate keeps ordinary exploration and a bad policy from reaching it.

Pure functions of numbers, no state: `brake(...)` returns the gated command and whether it changed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GateParams:
    """How early and how hard the gate brakes (deg, s, deg/s^2, fraction of the antagonist's limit)."""

    margin_deg: float = 3.0          # the joint stops at least this far inside the safe range
    lag_s: float = 0.1               # command -> muscle force: a period (delay, exhaust/fill, sensor latency)
    decel_dps2: float = 3000.0       # deceleration a finger's springs and the antagonist's brake achieve
    ramp_deg: float = 8.0            # the gate scales in over this much room
    brake_fraction: float = 0.4      # brake pressure: this fraction of the antagonist's limit (a stronger brake
                                     # throws a springy finger toward the other edge)
    kpa_per_deg: float = 4.0         # rise of the push over the antagonist per deg of room (~ 1 / (overshoot x gain))

    def check(self) -> None:
        if not (self.margin_deg >= 0 and self.lag_s >= 0 and self.decel_dps2 > 0 and self.ramp_deg > 0
                and 0 < self.brake_fraction <= 1 and self.kpa_per_deg > 0):
            raise ValueError(f"range gate parameters {self}: margin, lag >= 0; decel, ramp, kpa_per_deg > 0; "
                             "0 < brake_fraction <= 1")


def stopping_angle(angle: float, vel: float, toward: float, params: GateParams) -> float:
    """Where the joint would stop (deg) moving at `vel` (deg/s) if braking began after the lag; `toward` is +1 for the
    upper edge, -1 for the lower one (only motion toward that edge counts)."""
    v = max(toward * vel, 0.0)                                   # speed toward the edge
    return angle + toward * (v * params.lag_s + v * v / (2.0 * params.decel_dps2))


def room(angle: float, vel: float, lo: float, hi: float, params: GateParams) -> tuple[float, float]:
    """(room at the upper edge, room at the lower edge) in deg: distance from the predicted stop to edge - margin."""
    up = (hi - params.margin_deg) - stopping_angle(angle, vel, 1.0, params)
    down = stopping_angle(angle, vel, -1.0, params) - (lo + params.margin_deg)
    return float(up), float(down)


def brake(angle: float, vel: float, command_kpa, lo: float, hi: float, p_limit_kpa,
          params: GateParams = GateParams(), pressure_kpa=None) -> tuple[np.ndarray, bool]:
    """The gated (flexor, extensor) command in kPa and whether the gate changed it.

    angle (deg), vel (deg/s) and pressure_kpa (2,) are the latest measurement (no pressures: taken as 0,
    the strictest), [lo, hi] the safe range, p_limit_kpa the per-muscle limit (scalar or (2,)). The result
    stays within [0, p_limit]."""
    p = np.asarray(command_kpa, np.float64).reshape(2)                    # (2,) flexor, extensor
    lim = np.broadcast_to(np.asarray(p_limit_kpa, np.float64), (2,))
    held = np.zeros(2) if pressure_kpa is None else np.clip(np.asarray(pressure_kpa, np.float64).reshape(2), 0.0, lim)
    q = p.copy()
    up, down = room(float(angle), float(vel), float(lo), float(hi), params)
    edges = ((0, 1, up), (1, 0, down))                                      # flexor pushes up, extensor down
    for push, anta, r in edges:                 # the push toward each edge, against the command's antagonist
        q[push] = min(q[push], max(p[anta] + held[push] - held[anta] + params.kpa_per_deg * r, 0.0)) if r > 0 else 0.0
    # then one brake: the nearer edge's among those the joint is not moving away from
    toward = [e for e, sign in zip(edges, (1.0, -1.0)) if sign * float(vel) >= 0.0 and e[2] < params.ramp_deg]
    if toward:
        push, anta, r = min(toward, key=lambda e: e[2])
        s = max(r / params.ramp_deg, 0.0)
        q[push] = min(q[push], s * p[push])
        q[anta] = max(q[anta], (1.0 - s) * params.brake_fraction * lim[anta])
    q = np.clip(q, 0.0, lim)
    return q, bool(np.any(q != p))


def within(obs, command_kpa, lo: float, hi: float, p_limit_kpa, params: GateParams = GateParams()) -> np.ndarray:
    """`brake` from an observation [angle, velocity, p_flexor, p_extensor], without the flag: an exploration draw
    moved inside the gate's envelope."""
    o = np.asarray(obs, np.float64)
    return brake(o[0], o[1], command_kpa, lo, hi, p_limit_kpa, params, o[2:4])[0]
