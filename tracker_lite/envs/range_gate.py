"""A range-of-motion gate that brakes, and only where the joint could actually reach an edge.

Flexor (muscle 0) raises the angle, extensor (muscle 1) lowers it. From the measured angle and angular
velocity, the gate predicts where the joint would stop if braking began only after the plant's lag:

    stop = angle + v * lag + v^2 / (2 * decel)        (for v heading to that edge; v = 0 otherwise)

and compares it with the edge pulled in by `margin_deg`: `room` = (edge - margin) - stop. The measured
velocity is the mean over the last period (the angle's backward difference), so part of the motion it
reports is already done, and how much differs by plant: `lag_s` and `decel_dps2` are fitted per preset
(`PLANTS`) to where the simulated finger and manipulator actually stop. The manipulator, light and
strong, covers a 30 deg step within one period and has stopped when its 300 deg/s is reported; the
finger keeps moving (with one set for both, the manipulator's was braked at every ordinary overshoot and
shaken between its edges, or the finger came within 1 deg of its hard edge).

Per edge, with room r:
- a command may push toward the edge by at most `kpa_per_deg` x r more than the measured pressures do (a
  finger moves about 0.1-0.15 deg per kPa of difference, with overshoot: one step may not carry it to the
  edge, and a run of such steps converges a margin inside). Far from the edge (r >= `credit_deg`) the push
  is the pressure difference (a rising antagonist offsets a rising pusher, so a controller's co-contraction
  and a large step from rest pass); nearer the edge the antagonist's rise and the pusher's fall count less
  and less, since there the muscles' thresholds and strains make equal pressure changes anything but
  torque-neutral (with the raw difference, exploration's co-contraction changes dropped the joint 3-5 deg
  at the edge). A push that keeps the measured pressures is always allowed, so holding near an edge works;
- r < 0 (the nearer such edge), the joint's own momentum carries it past edge - margin: after both caps,
  the pusher is also scaled by 1 - s and
  the antagonist raised to at least s x brake, with s = -r / `ramp_deg` (at most 1), a brake in proportion
  to the predicted excess (a full vent and brake at the first excess threw a fast joint at the other edge).
A command pointing away from both edges, or one that the room allows, is never touched. The hard trip
(SafetyWrapper) stays the last line of defence; this gate keeps ordinary exploration and a bad policy from
reaching it (tests/envs/test_range_gate.py) and costs the tuned PID little (the same file bounds the cost).

Pure functions of numbers, no state: `brake(...)` returns the gated command and whether it changed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GateParams:
    """How early and how hard the gate brakes (deg, s, deg/s^2, fraction of the antagonist's limit)."""

    margin_deg: float = 3.0          # the joint stops at least this far inside the safe range
    lag_s: float = 0.05              # the measured (period-mean) velocity -> motion still to come before the brake
    decel_dps2: float = 3000.0       # deceleration a finger's springs and the antagonist's brake achieve
    ramp_deg: float = 20.0           # the brake grows to full over this much predicted excess
    brake_fraction: float = 0.4      # full brake: this fraction of the antagonist's limit (a stronger brake
                                     # throws a springy finger toward the other edge)
    kpa_per_deg: float = 4.0         # rise of the push over the measured pressures per deg of room
    credit_deg: float = 12.0         # room from which the push counts as the pressure difference

    def check(self) -> None:
        if not (self.margin_deg >= 0 and self.lag_s >= 0 and self.decel_dps2 > 0 and self.ramp_deg > 0
                and 0 < self.brake_fraction <= 1 and self.kpa_per_deg > 0 and self.credit_deg > 0):
            raise ValueError(f"range gate parameters {self}: margin, lag >= 0; decel, ramp, kpa_per_deg, "
                             "credit_deg > 0; 0 < brake_fraction <= 1")


# Fitted on the simulator (the tuned PID on each suite, prefill exploration and a bang-bang policy on p1):
# docs/results.md "The rig path over the emulator". Any other plant gets the finger's (the slower stop).
PLANTS = {"finger": GateParams(), "manip": GateParams(lag_s=0.02, decel_dps2=10000.0)}


def for_preset(preset: str | None) -> GateParams:
    """The gate's parameters for a plant preset ("finger", "manip"); the finger's for any other or None."""
    return PLANTS.get(preset or "", PLANTS["finger"])


def for_env(env) -> GateParams:
    """The parameters for a simulator env (its params name the preset); the finger's for a rig, which names none."""
    return for_preset(getattr(getattr(env, "params", None), "preset", None))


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


def _push(dp: float, da: float, credit: float) -> float:
    """The push toward an edge (kPa) of a pusher change dp and an antagonist change da: rises of the pusher and falls
    of the antagonist count fully, the opposite changes only at `credit` (0..1)."""
    return (dp if dp > 0 else credit * dp) - (credit * da if da > 0 else da)


def _limit_push(q: np.ndarray, held: np.ndarray, push: int, anta: int, r: float, params: GateParams) -> None:
    """Lower q[push] (then, if it is vented, raise q[anta]) until its push over `held` fits kpa_per_deg x max(r, 0)."""
    budget = params.kpa_per_deg * max(r, 0.0)
    credit = min(max(r, 0.0) / params.credit_deg, 1.0)
    da = q[anta] - held[anta]
    if _push(q[push] - held[push], da, credit) <= budget:
        return
    need = budget - _push(0.0, da, credit)                     # what the pusher's own change may add
    dp = need if need >= 0 else (need / credit if credit > 0 else -np.inf)
    q[push] = min(q[push], max(held[push] + dp, 0.0))
    left = budget - _push(q[push] - held[push], 0.0, credit)   # the pusher at 0 and still too much:
    q[anta] = max(q[anta], held[anta] - max(left, 0.0))        # the antagonist may fall by no more than is left


def brake(angle: float, vel: float, command_kpa, lo: float, hi: float, p_limit_kpa,
          params: GateParams = GateParams(), pressure_kpa=None) -> tuple[np.ndarray, bool]:
    """The gated (flexor, extensor) command in kPa and whether the gate changed it.

    angle (deg), vel (deg/s) and pressure_kpa (2,) are the latest measurement (no pressures: taken as 0,
    the strictest), [lo, hi] the safe range, p_limit_kpa the per-muscle limit (scalar or (2,)). The result
    stays within [0, p_limit]; the gate only lowers a pusher and raises an antagonist."""
    p = np.asarray(command_kpa, np.float64).reshape(2)                    # (2,) flexor, extensor
    lim = np.broadcast_to(np.asarray(p_limit_kpa, np.float64), (2,))
    held = np.zeros(2) if pressure_kpa is None else np.clip(np.asarray(pressure_kpa, np.float64).reshape(2), 0.0, lim)
    q = np.clip(p, 0.0, lim)
    p_in = q.copy()                                                        # the command, in range
    up, down = room(float(angle), float(vel), float(lo), float(hi), params)
    edges = ((0, 1, up), (1, 0, down))                                     # flexor pushes up, extensor down
    for push, anta, r in edges:
        _limit_push(q, held, push, anta, r, params)
    push, anta, r = min(edges, key=lambda e: e[2])
    if r < 0:          # momentum alone carries it past edge - margin: brake (after both caps, so the other edge's
        s = min(-r / params.ramp_deg, 1.0)                     # cap does not take back the antagonist's brake;
        q[push] = (1.0 - s) * min(q[push], p_in[push])         # nor the far edge's cap on venting raise the pusher)
        q[anta] = max(q[anta], s * params.brake_fraction * lim[anta])
    q = np.clip(q, 0.0, lim)
    q = np.where(np.abs(q - p_in) <= 1e-9, p_in, q)                      # rounding (1e-14 kPa) is no change
    return q, bool(np.any(q != p))


def within(obs, command_kpa, lo: float, hi: float, p_limit_kpa, params: GateParams = GateParams()) -> np.ndarray:
    """`brake` from an observation [angle, velocity, p_flexor, p_extensor], without the flag: an exploration draw
    moved inside the gate's envelope."""
    o = np.asarray(obs, np.float64)
    return brake(o[0], o[1], command_kpa, lo, hi, p_limit_kpa, params, o[2:4])[0]
