"""Parameters of the McKibben finger simulator: presets, participants and re-attachment draws.

Everything inside is SI (rad, m, N, Pa, s); the only
exceptions are fields whose name ends in `_deg` or `_kpa`. Parameters come in three layers
(muscle_sim.md section 6): the rig layer (muscles, pneumatics), the participant layer (the
joint: a person's finger or a rig unit) and the mount layer (strap tightness, moment arms,
sensor zero and gain, friction), re-drawn at every re-attachment.

Randomness: `streams(seed)` spawns four numpy Generators from one SeedSequence, in the fixed
order participant, re-attachment, process noise, sensor noise. A participant `random<N>` uses
stream 0 of seed N; `rfric<N>` is random<N>'s body (the same first draws of that stream) with a
sticking joint and a lagging sensor drawn next from it, so random<N>'s plant never changes; a re-attachment with seed S uses stream 1 of seed S, and the env's own
seed feeds streams 2 (process) and 3 (sensor), so changing the sensor noise never changes the
physics and a simulated person is the same whatever the env seed.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

RAD = math.pi / 180.0
PRESETS = ("manip", "finger")
PARTICIPANTS = ("nominal", "p1", "p2", "p3", "pf", "pf12")


@dataclass(frozen=True)
class MuscleParams:
    """One thin McKibben muscle with its tendon routing and pneumatic supply (SI)."""

    sign: float = 1.0           # +1 flexor, -1 extensor (its path shortens when theta rises)
    joint: int = 0              # index of the joint it crosses
    r: float = 0.010            # m, moment arm at the joint
    eps0: float = 0.05          # contraction at the neutral angle (mount tightness; < 0 is slack)
    L0: float = 0.10            # m, active length
    r0: float = 1.0e-3          # m, force radius
    beta0_deg: float = 18.0     # braid angle
    eta: float = 0.6            # thin-wall loss factor
    k: float = 1.3              # Tondu-Lopez end correction (>= 1)
    p_th: float = 15e3          # Pa, threshold pressure of the bladder
    k_el: float = 12.0          # N per unit strain, rubber elasticity
    k_lock: float = 300.0       # N per unit strain, braid lock when stretched past eps_lock
    eps_lock: float = -0.02
    h: float = 0.08             # friction fraction of the blocked force (hysteresis)
    f_c0: float = 0.02          # N, pressure-independent friction
    delta: float = 2e-4         # m, Dahl pre-sliding length
    c_v: float = 1.0            # N s/m, weak viscous force-velocity term
    tau_up: float = 0.040       # s, fill time constant
    tau_dn: float = 0.060       # s, exhaust time constant
    t_delay: float = 0.010      # s, pure delay (valve + line transport)
    slew: float = 5e6           # Pa/s, slew limit R_max
    reg_gain: float = 0.0       # regulator static gain error g_r (|g_r| <~ 0.01)
    reg_bias: float = 0.0       # Pa, regulator static offset b_r


@dataclass(frozen=True)
class JointParams:
    """One joint: inertia, passive stiffness, damping, gravity, limits, tremor (SI)."""

    inertia: float = 2e-5       # kg m^2
    grav: float = 3e-3          # N m, G = m g l_c
    c_g: float = 0.0            # +1 palm-down, -1 palm-up, 0 flexion plane horizontal
    phi0: float = 0.0           # rad, gravity phase
    k_j: float = 0.003          # N m/rad, linear passive stiffness
    theta_r: float = 0.0        # rad, passive rest angle of the linear spring
    theta_n: float = 0.0        # rad, neutral angle of the muscle kinematics
    b_j: float = 1e-3           # N m s/rad, viscous damping
    tau_c: float = 1e-3         # N m, Coulomb friction (bearing), smoothed by tanh(omega/omega_s)
    omega_s: float = 0.2        # rad/s, keep >= 0.1 (else the tanh is the stiffest term)
    theta_min: float = -30 * RAD
    theta_max: float = 45 * RAD
    k_lim: float = 5.0          # N m/rad, stop / soft-tissue stiffness
    b_lim: float = 0.02         # N m s/rad, stop damping (ramped in over lim_ramp)
    lim_ramp: float = 2.0 * RAD  # rad, penetration over which the stop damping ramps in
    k_x: float = 0.0            # N m, optional double-exponential end-range stiffening (HUMAN)
    theta_lo: float = -10 * RAD
    theta_hi: float = 70 * RAD
    theta_x: float = 10 * RAD
    tremor_sigma: float = 0.0   # N m, narrow-band tremor torque (process noise), 0 = off
    tremor_hz: float = 10.0
    # Joint (glove/strap/capsule) stiction: one Maxwell-slip element, a spring of stiffness fric_k
    # that slips at the break-away torque fric_tau0 + fric_per_pa (p_f + p_e); it grows with muscle
    # pressure because the inflated muscles press the straps on the skin. 0 = off (the arithmetic
    # of a friction-free joint is then untouched). A vented rest then lies anywhere in a band
    # theta_eq +- fric_tau0 / K_j, depending on the direction the joint came from.
    fric_tau0: float = 0.0      # N m, break-away torque with both muscles vented
    fric_per_pa: float = 0.0    # N m per Pa of summed muscle pressure
    fric_k: float = 5.0         # N m/rad, pre-sliding stiffness (elastic motion below break-away)
    fric_c: float = 0.01        # N m s/rad, bristle damping while stuck (damps the stiff stuck mode)


@dataclass(frozen=True)
class SensorParams:
    """Angle sensor (rotary encoder or IMU glove) and pressure sensors."""

    kind: str = "encoder"       # "encoder" (MANIP) or "imu" (HUMAN)
    quant_deg: float = 360.0 / 4096   # encoder step, or IMU output rounding
    noise_deg: float = 0.03     # white noise sigma
    latency_s: float = 0.001    # angle sampled at t - latency (must be < the control period)
    zero_deg: float = 0.0       # sensor zero offset (o_e / o_s, re-drawn at re-attachment)
    gain: float = 1.0           # IMU gain error g_s (1 for the encoder)
    bias_tau_s: float = 30.0    # IMU bias Ornstein-Uhlenbeck time constant (c_g != 0)
    bias_sigma_deg: float = 0.0  # IMU bias OU stationary sigma (c_g != 0); 0 for the encoder
    bias_rw_deg: float = 0.0    # IMU bias random walk, deg/sqrt(s) (c_g == 0)
    p_noise_kpa: float = 1.0    # pressure sensor noise sigma
    p_offset_kpa: tuple[float, ...] = (0.0, 0.0)  # per muscle, U(+-1 % FS) on a real rig
    p_quant_kpa: float = 0.1    # pressure reading resolution (the wire unit)


@dataclass(frozen=True)
class SimParams:
    """The full parameter set of one simulated rig + person + mount."""

    preset: str = "manip"
    participant: str = "nominal"
    muscles: tuple[MuscleParams, ...] = (MuscleParams(), MuscleParams(sign=-1.0))
    joints: tuple[JointParams, ...] = (JointParams(),)
    sensor: SensorParams = field(default_factory=SensorParams)
    p_max: float = 500e3        # Pa, hard limit of the muscles and of the regulator
    p_fs: float = 500e3         # Pa, regulator full scale
    dac_bits: int = 8           # ESP32 DAC: 8 bit, q_u = p_fs / 255
    dt: float = 0.001           # s, integrator substep (RK4); refused above the stability bound
    task_range_deg: tuple[float, float] = (-25.0, 40.0)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def n_muscles(self) -> int:
        return len(self.muscles)


def to_dict(params: SimParams) -> dict[str, Any]:
    """The parameter set as plain dicts/lists (JSON-friendly)."""
    return dataclasses.asdict(params)


# ----------------------------------------------------------------------------------- presets
def manip() -> SimParams:
    """The 2-link manipulator rig with a 12-bit rotary encoder (range about -25..40 deg)."""
    return SimParams(preset="manip", task_range_deg=(-25.0, 40.0), dt=0.001)


def human() -> SimParams:
    """The index-finger MCP with an IMU data glove (range about 0..40 deg)."""
    joint = JointParams(
        inertia=5e-5, grav=7.5e-3, c_g=0.0, k_j=0.035, theta_r=20 * RAD, b_j=5e-3,
        tau_c=0.0, omega_s=0.2, theta_min=-20 * RAD, theta_max=90 * RAD, k_lim=10.0,
        b_lim=0.03)    # k_lim, b_lim: muscle_sim.md has 1 N m/rad, but then the extensor at
                       # P_max presses 4 deg into the soft limit (property 11 allows 2 deg)
    sensor = SensorParams(kind="imu", quant_deg=0.1, noise_deg=0.5, latency_s=0.020,
                          bias_tau_s=30.0, bias_sigma_deg=1.0, bias_rw_deg=0.1)
    return SimParams(preset="finger", joints=(joint,), sensor=sensor,
                     task_range_deg=(0.0, 40.0), dt=0.002)


def preset_params(preset: str) -> SimParams:
    """Nominal parameters of a preset: 'manip' or 'finger' (alias 'human')."""
    if preset == "manip":
        return manip()
    if preset in ("finger", "human"):
        return human()
    raise ValueError(f"unknown simulator preset {preset!r}: use 'manip' or 'finger'")


# ------------------------------------------------------------------------------ seed streams
def streams(seed: int) -> list[np.random.Generator]:
    """Four Generators [participant, reattach, process, sensor] spawned from SeedSequence(seed)."""
    if seed is None or int(seed) < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    return [np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(4)]


def _scale_muscles(params: SimParams, **mult: float) -> tuple[MuscleParams, ...]:
    return tuple(replace(m, **{k: getattr(m, k) * v for k, v in mult.items()}) for m in params.muscles)


# ------------------------------------------------------------------------------- participants
# Ranges a participant (HUMAN) or rig unit (MANIP) may take; every draw is clipped to them.
HUMAN_RANGES = {
    "size": (0.85, 1.15), "inertia": (3e-5, 1e-4), "grav": (4e-3, 12e-3), "k_j": (0.025, 0.05),
    "theta_r": (5 * RAD, 35 * RAD), "b_j": (2e-3, 2e-2), "zeta": (0.8, 2.0), "r": (7e-3, 14e-3),
    "limit_shift": (-10 * RAD, 10 * RAD), "tremor_sigma": (0.0, 2e-4),
}
# Friction participants rfric<N> (finger): the vented rest band's width (deg, log-uniform), the break-away's
# growth with summed muscle pressure (N m per Pa; pf has 3e-8) and the glove's latency (s; it must stay below
# the 100 ms control period, and the nominal glove's 20 ms is the least).
FRICTION_RANGES = {"band_deg": (0.5, 15.0), "fric_per_pa": (1e-8, 4e-8), "latency_s": (0.020, 0.080)}
MANIP_RANGES = {
    "inertia": (1e-5, 5e-5), "k_j": (0.0, 0.01), "grav": (0.0, 5e-3), "friction_mult": (0.3, 3.0),
    "stop_shift": (-3 * RAD, 3 * RAD),
}
UNIT_SPREAD = (0.85, 1.15)     # eta, k, h per muscle: +-10-20 % unit-to-unit spread
MUSCLE_RANGES = {"eta": (0.4, 0.8), "k": (1.1, 1.6), "h": (0.03, 0.15)}


def _human_joint(base: SimParams, d: dict[str, float]) -> SimParams:
    s = d["size"]
    j0 = base.joints[0]
    inertia = float(np.clip(j0.inertia * s ** 5, *HUMAN_RANGES["inertia"]))
    k_j = d["k_j"]
    b_j = float(np.clip(2.0 * d["zeta"] * math.sqrt(k_j * inertia), *HUMAN_RANGES["b_j"]))
    joint = replace(
        j0, inertia=inertia, grav=float(np.clip(j0.grav * s ** 4, *HUMAN_RANGES["grav"])),
        k_j=k_j, theta_r=d["theta_r"], b_j=b_j,
        theta_min=j0.theta_min + d["limit_shift"], theta_max=j0.theta_max + d["limit_shift"],
        tremor_sigma=d["tremor_sigma"], fric_tau0=d.get("fric_tau0", 0.0),
        fric_per_pa=d.get("fric_per_pa", 0.0))
    r = float(np.clip(base.muscles[0].r * s, *HUMAN_RANGES["r"]))
    muscles = tuple(replace(m, r=r) for m in base.muscles)
    if "band_deg" in d:     # the vented rest band's width is what is drawn; the break-away follows from it
        joint = replace(joint, fric_tau0=_tau0_for_band(joint, muscles, d["band_deg"] * RAD))
    d.update(inertia=inertia, b_j=b_j, r=r, fric_tau0=joint.fric_tau0)
    sensor = replace(base.sensor, latency_s=d["latency_s"]) if "latency_s" in d else base.sensor
    return replace(base, joints=(joint,), muscles=muscles, sensor=sensor)


def _vented_torque(j: JointParams, muscles: tuple[MuscleParams, ...], theta: float) -> float:
    """Net static torque (N m) at theta with both muscles vented: the slack-or-stretched rubber of each muscle
    (sim.static_force at p = 0), the passive spring and the stops. Bounded by the band test in
    tests/envs/test_friction.py, which measures the band on the simulator itself."""
    tq = -j.k_j * (theta - j.theta_r) + j.grav * j.c_g * math.cos(theta + j.phi0)
    for m in muscles:
        e = min(max(m.eps0 + m.sign * m.r * (theta - j.theta_n) / m.L0, -0.10), 0.45)
        f = -m.k_el * e + (m.k_lock * (m.eps_lock - e) if e < m.eps_lock else 0.0)
        tq += m.sign * m.r * max(f, 0.0)
    tq -= j.k_lim * max(theta - j.theta_max, 0.0) - j.k_lim * max(j.theta_min - theta, 0.0)
    return tq


def _solve_torque(j, muscles, target: float) -> float:
    """The angle (rad) where the vented torque equals `target` (the torque falls as theta rises)."""
    a, b = j.theta_min - 60 * RAD, j.theta_max + 60 * RAD
    for _ in range(60):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if _vented_torque(j, muscles, mid) > target else (a, mid)
    return 0.5 * (a + b)


def _tau0_for_band(j: JointParams, muscles: tuple[MuscleParams, ...], band: float) -> float:
    """Vented break-away torque (N m) whose rest band (the angles where the vented torque is within +-tau0)
    is `band` (rad) wide; the band is not 2 tau0 / K_j where a vented muscle's rubber is stretched inside it."""
    lo, hi = 0.0, 0.5 * band * (j.k_j + 1.0)
    for _ in range(60):
        t0 = 0.5 * (lo + hi)
        w = _solve_torque(j, muscles, -t0) - _solve_torque(j, muscles, t0)
        lo, hi = (t0, hi) if w < band else (lo, t0)
    return 0.5 * (lo + hi)


def _manip_joint(base: SimParams, d: dict[str, float]) -> SimParams:
    j0 = base.joints[0]
    f = d["friction_mult"]
    joint = replace(j0, inertia=d["inertia"], k_j=d["k_j"], grav=d["grav"], b_j=j0.b_j * f,
                    tau_c=j0.tau_c * f, theta_min=j0.theta_min + d["stop_shift"],
                    theta_max=j0.theta_max + d["stop_shift"])
    return replace(base, joints=(joint,))


# Hand-picked participants: p1 a small, stiff hand; p2 a relaxed hand with a low rest angle;
# p3 a large, well-damped hand (HUMAN). For MANIP they are three rig units.
# pf (finger only): p1's hand in a glove whose joint sticks: break-away 2.5 mN m vented (a rest band of
# about +-3.2 deg at its K_j) growing by 3 mN m per 100 kPa of muscle pressure, as the issue-27 rig.
# pf12: the same hand with a vented rest band of 12 deg (break-away 0.5 * 12 deg * K_j), the widest seen on a
# person whose rig tuning then failed.
_NAMED = {
    "finger": {
        "p1": dict(size=0.92, k_j=0.045, theta_r=25 * RAD, zeta=1.2, limit_shift=-5 * RAD, tremor_sigma=0.0),
        "p2": dict(size=1.0, k_j=0.028, theta_r=10 * RAD, zeta=1.6, limit_shift=3 * RAD, tremor_sigma=0.0),
        "p3": dict(size=1.1, k_j=0.038, theta_r=30 * RAD, zeta=1.9, limit_shift=0.0, tremor_sigma=0.0),
        "pf": dict(size=0.92, k_j=0.045, theta_r=25 * RAD, zeta=1.2, limit_shift=-5 * RAD, tremor_sigma=0.0,
                   fric_tau0=2.5e-3, fric_per_pa=3e-8),
        "pf12": dict(size=0.92, k_j=0.045, theta_r=25 * RAD, zeta=1.2, limit_shift=-5 * RAD, tremor_sigma=0.0,
                     band_deg=12.0, fric_per_pa=3e-8),
    },
    "manip": {
        "p1": dict(inertia=1.5e-5, k_j=0.002, grav=1e-3, friction_mult=0.6, stop_shift=1 * RAD),
        "p2": dict(inertia=3e-5, k_j=0.006, grav=2e-3, friction_mult=1.5, stop_shift=-2 * RAD),
        "p3": dict(inertia=2.5e-5, k_j=0.004, grav=0.0, friction_mult=2.5, stop_shift=0.0),
    },
}
_NAMED_UNITS = {  # per-muscle (eta, k, h) multipliers, flexor then extensor
    "p1": ((1.05, 0.95, 1.1), (0.95, 1.02, 0.9)),
    "p2": ((0.9, 1.05, 1.2), (1.0, 1.0, 1.0)),
    "p3": ((1.1, 1.1, 0.85), (0.92, 0.97, 1.15)),
    "pf": ((1.05, 0.95, 1.1), (0.95, 1.02, 0.9)),
    "pf12": ((1.05, 0.95, 1.1), (0.95, 1.02, 0.9)),
}


def _apply_units(params: SimParams, units: tuple[tuple[float, float, float], ...]) -> SimParams:
    muscles = []
    for m, (fe, fk, fh) in zip(params.muscles, units):
        muscles.append(replace(
            m, eta=float(np.clip(m.eta * fe, *MUSCLE_RANGES["eta"])),
            k=float(np.clip(m.k * fk, *MUSCLE_RANGES["k"])),
            h=float(np.clip(m.h * fh, *MUSCLE_RANGES["h"]))))
    return replace(params, muscles=tuple(muscles))


def draw_participant(preset: str, rng: np.random.Generator, clip: bool = True) -> dict[str, Any]:
    """Draw a participant (HUMAN) or rig unit (MANIP) layer from the documented ranges."""
    c = (lambda x, lo_hi: float(np.clip(x, *lo_hi))) if clip else (lambda x, lo_hi: float(x))
    if preset in ("finger", "human"):
        R = HUMAN_RANGES
        k_j = 0.035 * math.exp(rng.normal(0.0, math.log(0.05 / 0.035) / 1.645))
        d = dict(size=c(rng.normal(1.0, 0.064), R["size"]), k_j=c(k_j, R["k_j"]),
                 theta_r=c(rng.uniform(*R["theta_r"]), R["theta_r"]),
                 zeta=c(math.exp(rng.uniform(math.log(0.8), math.log(2.0))), R["zeta"]),
                 limit_shift=c(rng.uniform(-10 * RAD, 10 * RAD), R["limit_shift"]),
                 tremor_sigma=c(rng.uniform(0.0, 1e-4), R["tremor_sigma"]))
    elif preset == "manip":
        R = MANIP_RANGES
        d = dict(inertia=c(math.exp(rng.uniform(math.log(1e-5), math.log(5e-5))), R["inertia"]),
                 k_j=c(rng.uniform(0.0, 0.01), R["k_j"]), grav=c(rng.uniform(0.0, 5e-3), R["grav"]),
                 friction_mult=c(math.exp(rng.uniform(math.log(0.3), math.log(3.0))), R["friction_mult"]),
                 stop_shift=c(rng.uniform(-3 * RAD, 3 * RAD), R["stop_shift"]))
    else:
        raise ValueError(f"unknown simulator preset {preset!r}: use 'manip' or 'finger'")
    d["units"] = tuple(tuple(float(x) for x in rng.uniform(*UNIT_SPREAD, size=3)) for _ in range(2))
    return d


def draw_friction(rng: np.random.Generator) -> dict[str, float]:
    """A sticking joint and a lagging glove (finger preset): rest band, pressure growth of the break-away, latency."""
    R = FRICTION_RANGES
    lo, hi = R["band_deg"]
    return dict(band_deg=float(math.exp(rng.uniform(math.log(lo), math.log(hi)))),
                fric_per_pa=float(rng.uniform(*R["fric_per_pa"])),
                latency_s=float(rng.uniform(*R["latency_s"])))


def apply_participant(base: SimParams, draw: dict[str, Any]) -> SimParams:
    """Base (nominal) parameters with a participant / rig-unit draw applied."""
    d = dict(draw)
    units = d.pop("units", None)
    p = _human_joint(base, d) if base.preset == "finger" else _manip_joint(base, d)
    return _apply_units(p, units) if units else p


def participant_params(preset: str, participant: str = "nominal") -> tuple[SimParams, dict[str, Any]]:
    """Parameters and the recorded draw for 'nominal', 'p1'..'p3', 'pf', 'pf12' (finger), 'random<N>' or
    'rfric<N>' (finger: random<N> with a sticking joint and a lagging glove)."""
    base = preset_params(preset)
    preset = base.preset
    if participant == "nominal":
        return base, {}
    if participant in _NAMED["finger"] and participant not in _NAMED[preset]:
        raise ValueError(f"participant {participant!r} exists on the finger preset only; use --preset finger")
    if participant in _NAMED[preset]:
        draw = dict(_NAMED[preset][participant], units=_NAMED_UNITS[participant])
    else:
        m = re.fullmatch(r"(random|rfric)(\d+)", participant)
        if not m:
            raise ValueError(f"unknown participant {participant!r}: use nominal, p1, p2, p3, pf, pf12 (finger), random<N> "
                             "(e.g. random7) or rfric<N> (finger, random<N> with joint friction and sensor lag)")
        if m.group(1) == "rfric" and preset != "finger":
            raise ValueError(f"participant {participant!r} exists on the finger preset only; use --preset finger")
        rng = streams(int(m.group(2)))[0]
        draw = draw_participant(preset, rng)
        if m.group(1) == "rfric":
            draw.update(draw_friction(rng))
    p = apply_participant(base, draw)
    return replace(p, participant=participant), draw


# ---------------------------------------------------------------------------------- mounting
@dataclass(frozen=True)
class MountDraw:
    """One re-attachment (mount layer); `zero()` is the identity."""

    d_eps0: tuple[float, ...] = (0.0, 0.0)    # strap tightness change per muscle
    r_mult: tuple[float, ...] = (1.0, 1.0)    # moment-arm multiplier per muscle
    h_mult: tuple[float, ...] = (1.0, 1.0)    # friction multiplier per muscle
    zero_deg: float = 0.0                     # sensor zero offset
    gain: float = 1.0                         # sensor gain

    @staticmethod
    def zero() -> "MountDraw":
        return MountDraw()


MOUNT_RANGES = {
    "finger": {"d_eps0": (-0.02, 0.02), "r_mult": (0.9, 1.1), "h_mult": (0.6, 1.6),
               "zero_deg": (-9.0, 9.0), "gain": (0.91, 1.09)},
    "manip": {"d_eps0": (-0.015, 0.015), "r_mult": (0.97, 1.03), "h_mult": (0.7, 1.4),
              "zero_deg": (-0.9, 0.9), "gain": (1.0, 1.0)},
}


def draw_mount(preset: str, rng: np.random.Generator, m: int = 2, clip: bool = True) -> MountDraw:
    """Draw a re-attachment from the mount-layer table (muscle_sim.md section 6)."""
    R = MOUNT_RANGES["finger" if preset in ("finger", "human") else "manip"]
    human_ = preset in ("finger", "human")
    c = (lambda x, k: np.clip(x, *R[k])) if clip else (lambda x, k: np.asarray(x))
    d_eps0 = c(rng.normal(0.0, 0.01 if human_ else 0.005, size=m), "d_eps0")
    r_mult = c(rng.uniform(*((0.9, 1.1) if human_ else (0.97, 1.03)), size=m), "r_mult")
    h_mult = c(np.exp(rng.normal(0.0, 0.15 if human_ else 0.1, size=m)), "h_mult")
    zero = c(rng.normal(0.0, 3.0 if human_ else 0.3), "zero_deg")
    gain = c(rng.normal(1.0, 0.03), "gain") if human_ else np.asarray(1.0)
    return MountDraw(tuple(map(float, d_eps0)), tuple(map(float, r_mult)), tuple(map(float, h_mult)),
                     float(zero), float(gain))


def apply_mount(base: SimParams, mount: MountDraw) -> SimParams:
    """Parameters with a mount draw applied to the pre-mount `base`; a zero draw is the identity."""
    if len(mount.d_eps0) != base.n_muscles:
        raise ValueError(f"mount draw has {len(mount.d_eps0)} muscles, params have {base.n_muscles}")
    muscles = tuple(
        replace(m, eps0=m.eps0 + de, r=m.r * rm, h=m.h * hm)
        for m, de, rm, hm in zip(base.muscles, mount.d_eps0, mount.r_mult, mount.h_mult))
    sensor = replace(base.sensor, zero_deg=base.sensor.zero_deg + mount.zero_deg,
                     gain=base.sensor.gain * mount.gain)
    return replace(base, muscles=muscles, sensor=sensor)
