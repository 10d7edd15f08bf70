"""Property checks of muscle_sim.md section 7, each a function that raises AssertionError.

The hypothesis tests run them on the real model; test_sim_broken.py runs each on a
deliberately wrong model and expects the AssertionError, so every check is shown able to fail.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from tracker_lite.envs.params import RAD, SimParams, preset_params
from tracker_lite.envs.sim import MuscleSim, free_contraction, safe_dt, stability_bound, static_force

DEG = 1.0 / RAD


# ------------------------------------------------------------------------------- builders
def with_muscles(P: SimParams, **kw) -> SimParams:
    """Both muscles changed alike."""
    return replace(P, muscles=tuple(replace(m, **kw) for m in P.muscles))


def with_joint(P: SimParams, **kw) -> SimParams:
    return replace(P, joints=(replace(P.joints[0], **kw),))


def no_hysteresis(P: SimParams) -> SimParams:
    return with_muscles(P, h=0.0, f_c0=0.0)


def fit_dt(P: SimParams) -> SimParams:
    """Lower dt when a variant's stability bound is below it (the bound is not monotone in the
    parameters: removing stiffness speeds up an overdamped mode)."""
    return P if P.dt <= stability_bound(P) else replace(P, dt=safe_dt(P))


def run(sim: MuscleSim, acts_kpa, period: float = 0.1) -> np.ndarray:
    """Hold each (p_f, p_e) kPa for one period; rows (theta_deg, omega, p_f, p_e, z_f, z_e, T_f, T_e)."""
    out = []
    for a in acts_kpa:
        sim.advance((float(a[0]) * 1e3, float(a[1]) * 1e3), period)
        out.append(sim.state() + sim.tensions())
    arr = np.array(out)
    arr[:, 0] *= DEG
    return arr


# ----------------------------------------------------------------------- 1. bounded state
def check_bounded(P: SimParams, acts_kpa, check: bool = True) -> None:
    """No NaN/inf; 0 <= p <= P_max; |z| <= 1; theta within limits +- 3 deg; |omega| < 50; T >= 0."""
    sim = MuscleSim(P, check=check)
    x = run(sim, acts_kpa)
    j = P.joints[0]
    assert np.all(np.isfinite(x)), "state became non-finite"
    assert np.all(x[:, 2:4] >= 0.0) and np.all(x[:, 2:4] <= P.p_max), "pressure out of [0, P_max]"
    assert np.all(np.abs(x[:, 4:6]) <= 1.0), "hysteresis state out of [-1, 1]"
    assert np.all(x[:, 0] >= j.theta_min * DEG - 3) and np.all(x[:, 0] <= j.theta_max * DEG + 3), \
        f"angle {x[:, 0].min():.1f}..{x[:, 0].max():.1f} deg beyond the limits +- 3 deg"
    assert np.all(np.abs(x[:, 1]) < 50.0), f"|omega| reached {np.abs(x[:, 1]).max():.1f} rad/s"
    assert np.all(x[:, 6:8] >= 0.0), "negative tendon tension"


# ------------------------------------------------------------------- 3. zero pressure rest
def check_zero_rest(P: SimParams, theta0_deg: float, check: bool = True, secs: float = 3.0) -> None:
    """Vented, from rest at theta0: after 3 s |theta - theta_eq| < 0.5 deg."""
    sim = MuscleSim(P, check=check)
    eq = sim.rest_angle() * DEG
    sim.reset(theta0_deg * RAD)
    x = run(sim, [(0.0, 0.0)] * int(round(secs / 0.1)))
    assert abs(x[-1, 0] - eq) < 0.5, f"vented joint at {x[-1, 0]:.2f} deg after {secs} s, rest is {eq:.2f}"


# -------------------------------------------------------------------------- 4. dissipation
def check_dissipation(P: SimParams, theta0_deg: float, omega0: float, check: bool = True,
                      secs: float = 1.0, dt_sample: float = 0.005) -> None:
    """Vented, F_c0 = 0: mechanical energy is non-increasing (relative tolerance 1e-9 per sample)."""
    P = fit_dt(with_joint(with_muscles(P, f_c0=0.0), tremor_sigma=0.0))    # no process noise
    sim = MuscleSim(P, check=check)
    sim.reset(theta0_deg * RAD)
    sim.om = omega0
    e_prev = sim.energy()
    for _ in range(int(round(secs / dt_sample))):
        sim.advance((0.0, 0.0), dt_sample)
        e = sim.energy()
        assert e <= e_prev + 1e-9 * abs(e_prev) + 1e-15, f"energy rose from {e_prev:.6e} to {e:.6e} J"
        e_prev = e


# ------------------------------------------------------------------------- 5. pressure lag
def pressure_trace(P: SimParams, u_kpa: float, secs: float, check: bool = True, start_kpa: float = 0.0):
    """Flexor pressure (Pa) sampled every substep after a step command to u (from start, settled)."""
    sim = MuscleSim(P, check=check)
    dt = P.dt
    if start_kpa:
        for _ in range(int(round(1.0 / dt))):
            sim.advance((start_kpa * 1e3, 0.0), dt)
    t, p = [0.0], [sim.p[0]]
    for k in range(int(round(secs / dt))):
        sim.advance((u_kpa * 1e3, 0.0), dt)
        t.append((k + 1) * dt)
        p.append(sim.p[0])
    return np.array(t), np.array(p)


def check_pressure_lag(P: SimParams, u_kpa: float, spec=None, check: bool = True) -> None:
    """Step up then down: no motion before T_d, monotone, no overshoot, |p'| <= R_max,
    63 % at T_d + tau (when the slew limit is not reached), exhaust no faster than fill."""
    m = spec if spec is not None else P.muscles[0]
    dt = P.dt
    u = u_kpa * 1e3
    t, p = pressure_trace(P, u_kpa, 0.6, check=check)
    before = t < m.t_delay - 1e-12
    assert np.all(p[before] == 0.0), "pressure moved before the delay T_d"
    dp = np.diff(p)
    assert np.all(dp >= -1e-9), "pressure not monotone after a step up"
    assert np.all(p <= u + 1e-6), "pressure overshot the command"
    assert np.all(np.abs(dp) <= m.slew * dt * (1 + 1e-9) + 1e-9), "|dp/dt| exceeded R_max"
    if u <= m.slew * m.tau_up:
        t63 = t[np.argmax(p >= 0.632 * u)]
        assert abs(t63 - (m.t_delay + m.tau_up)) <= dt + 1e-9, \
            f"63 % reached at {t63 * 1e3:.1f} ms, expected {(m.t_delay + m.tau_up) * 1e3:.1f} ms"
    # exhaust from a settled u: tau_dn >= tau_up shows as a slower fall than rise
    t2, q = pressure_trace(P, 0.0, 0.6, check=check, start_kpa=u_kpa)
    assert np.all(np.diff(q) <= 1e-6 * u + 1e-9), "pressure not monotone after a step down"
    assert np.all(q >= -1e-9), "pressure went negative"
    rise = t[np.argmax(p >= 0.5 * u)]
    fall = t2[np.argmax(q <= 0.5 * u)]
    assert fall >= rise - 1e-9, f"exhaust (50 % in {fall * 1e3:.0f} ms) faster than fill ({rise * 1e3:.0f} ms)"


# -------------------------------------------------------------------- 6. monotone static map
def settled(P: SimParams, pf_kpa: float, pe_kpa: float, secs: float = 3.0, check: bool = True) -> float:
    sim = MuscleSim(fit_dt(P), check=check)
    return float(run(sim, [(pf_kpa, pe_kpa)] * int(round(secs / 0.1)))[-1, 0])


def check_monotone_static(P: SimParams, fixed_kpa: float, grid_kpa, check: bool = True) -> None:
    """h = 0: settled theta non-decreasing in p_f at fixed p_e, non-increasing in p_e at fixed p_f."""
    P = no_hysteresis(P)
    grid = sorted(grid_kpa)
    up = [settled(P, g, fixed_kpa, check=check) for g in grid]
    dn = [settled(P, fixed_kpa, g, check=check) for g in grid]
    assert all(b >= a - 0.05 for a, b in zip(up, up[1:])), f"theta not non-decreasing in p_f: {np.round(up, 2)}"
    assert all(b <= a + 0.05 for a, b in zip(dn, dn[1:])), f"theta not non-increasing in p_e: {np.round(dn, 2)}"


# -------------------------------------------------------------------- 7. branch monotonicity
def check_branch_monotone(P: SimParams, pe_kpa: float = 50.0, secs: float = 10.0, top_kpa: float = 250.0,
                          check: bool = True) -> None:
    """h > 0, no noise: during a slow p_f ramp from a settled state theta (every 100 ms) is
    non-decreasing within 0.05 deg going up, non-increasing going down."""
    P = fit_dt(with_joint(P, tremor_sigma=0.0))
    sim = MuscleSim(P, check=check)
    n = int(round(secs / 0.1))
    run(sim, [(0.0, pe_kpa)] * 50)                # settle (MANIP's bearing friction is slow)
    up = run(sim, [(u, pe_kpa) for u in np.linspace(0.0, top_kpa, n)])[:, 0]
    run(sim, [(top_kpa, pe_kpa)] * 30)
    dn = run(sim, [(u, pe_kpa) for u in np.linspace(top_kpa, 0.0, n)])[:, 0]
    assert np.all(np.isfinite(up)) and np.all(np.isfinite(dn)), "non-finite angle"
    assert np.diff(up).min() >= -0.05, f"angle fell by {-np.diff(up).min():.3f} deg on a rising ramp"
    assert np.diff(dn).max() <= 0.05, f"angle rose by {np.diff(dn).max():.3f} deg on a falling ramp"


# ------------------------------------------------------------------------ 8. hysteresis loop
def loop(P: SimParams, period_s: float, pe_kpa: float = 50.0, pmax_kpa: float = 250.0,
         check: bool = True) -> tuple[float, float]:
    """(area in deg kPa, mean descending-minus-ascending angle) of the 2nd cycle of a p_f triangle."""
    sim = MuscleSim(fit_dt(P), check=check)
    n = int(round(period_s / 0.1))
    half = n // 2
    tri = np.concatenate([np.linspace(0, pmax_kpa, half, endpoint=False),
                          np.linspace(pmax_kpa, 0, n - half, endpoint=False)])
    run(sim, [(0.0, pe_kpa)] * 10)
    run(sim, [(u, pe_kpa) for u in tri])
    y = run(sim, [(u, pe_kpa) for u in tri])[:, 0]
    x = tri
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    asc, desc = y[:half], y[half:][::-1]
    x_desc = x[half:][::-1]
    gap = float(np.mean(np.interp(x[:half], x_desc, desc) - asc))
    return area, gap


A_NOMINAL = 1000.0      # deg kPa: the nominal HUMAN loop at 20 s (muscle_sim.md section 5: 1022)


def check_hysteresis(P: SimParams, period_s: float, check: bool = True) -> None:
    """Loop area > 30 % of nominal, descending above ascending, area changes < 20 % when the
    period doubles; with h = F_c0 = 0 the area falls by >= 40 % when the period doubles."""
    a1, gap = loop(P, period_s, check=check)
    a2, _ = loop(P, 2 * period_s, check=check)
    assert a1 > 0.3 * A_NOMINAL, f"loop area {a1:.0f} deg kPa below 30 % of nominal"
    assert gap > 0.0, "descending branch not above the ascending one"
    assert abs(a2 - a1) < 0.2 * a1, f"area changed {a1:.0f} -> {a2:.0f} when the period doubled"
    b1, _ = loop(no_hysteresis(P), period_s, check=check)
    b2, _ = loop(no_hysteresis(P), 2 * period_s, check=check)
    assert b2 <= 0.6 * b1, f"lag-only area fell only {b1:.0f} -> {b2:.0f} when the period doubled"


def check_area_monotone_in_h(P: SimParams, hs, period_s: float = 10.0, check: bool = True) -> None:
    areas = [loop(with_muscles(P, h=h), period_s, check=check)[0] for h in sorted(hs)]
    assert all(b > a for a, b in zip(areas, areas[1:])), f"area not increasing in h: {np.round(areas)}"


# --------------------------------------------------------------------------- 11. joint limits
HELD_PAST_LIMIT_DEG = 2.0     # where the stop holds the joint against P_max (the stop's design, sim.py)
IMPACT_PAST_LIMIT_DEG = 4.0   # how far the joint may run into the soft stop on arrival at speed: up to
                              # 3.03 deg (manip) and 2.28 deg (finger) over 802 random participants each,
                              # sampled every 10 ms; the hold itself stays within 1.2 deg


def check_joint_limits(P: SimParams, check: bool = True) -> None:
    """(P_max, 0) or (0, P_max) held 5 s: the joint runs at most 4 deg into the stop and settles within 2 deg.

    Sampled every 10 ms: the impact's peak lasts a few tens of ms, so 100 ms samples catch it or not
    depending on the participant's timing.
    """
    j = P.joints[0]
    pm = P.p_max / 1e3
    lo, hi = j.theta_min * DEG, j.theta_max * DEG
    for a in ((pm, 0.0), (0.0, pm)):
        th = run(MuscleSim(P, check=check), [a] * 500, period=0.01)[:, 0]      # (500,) deg, 5 s
        assert th.max() <= hi + IMPACT_PAST_LIMIT_DEG and th.min() >= lo - IMPACT_PAST_LIMIT_DEG, \
            f"angle {th.min():.2f}..{th.max():.2f} deg ran more than {IMPACT_PAST_LIMIT_DEG} deg past the limits"
        held = th[-100:]                                                       # the last second
        assert held.max() <= hi + HELD_PAST_LIMIT_DEG and held.min() >= lo - HELD_PAST_LIMIT_DEG, \
            f"held angle {held.min():.2f}..{held.max():.2f} deg beyond the limits +- {HELD_PAST_LIMIT_DEG} deg"


# ---------------------------------------------------------------------- 12. time-step convergence
def check_convergence(P: SimParams, acts_kpa, check: bool = True) -> float:
    """The run at dt and at dt / 2 differ by < 0.1 deg; returns the max difference."""
    a = run(MuscleSim(P, check=check), acts_kpa)[:, 0]
    b = run(MuscleSim(replace(P, dt=P.dt / 2), check=check), acts_kpa)[:, 0]
    err = float(np.max(np.abs(a - b))) if np.all(np.isfinite(a)) else math.inf
    assert err < 0.1, f"dt and dt/2 differ by {err:.3f} deg"
    return err


# ------------------------------------------------------------------------ 13. mirror symmetry
def symmetric(P: SimParams) -> SimParams:
    j = P.joints[0]
    lim = max(abs(j.theta_min), abs(j.theta_max))
    P = with_joint(P, grav=0.0, theta_r=j.theta_n, theta_min=-lim + j.theta_n, theta_max=lim + j.theta_n,
                   k_x=0.0)
    m0 = P.muscles[0]
    return replace(P, muscles=(m0, replace(m0, sign=-1.0)))


def check_mirror(P: SimParams, acts_kpa, check: bool = True) -> None:
    """Swapping p_f and p_e maps theta - theta_n to -(theta - theta_n)."""
    thn = P.joints[0].theta_n * DEG
    a = run(MuscleSim(P, check=check), acts_kpa)[:, 0] - thn
    b = run(MuscleSim(P, check=check), [(y, x) for x, y in acts_kpa])[:, 0] - thn
    assert np.max(np.abs(a + b)) < 1e-6, f"mirror broken by {np.max(np.abs(a + b)):.2e} deg"


# ---------------------------------------------------------------------- 14. static force laws
def check_force_laws(m, p_max: float = 500e3, sm20: bool = True) -> None:
    """F_s rises with p, falls with eps on [0, eps_free(p)]; eps_free rises with p and stays below
    the Tondu-Lopez maximum (1 - 1 / (sqrt 3 cos beta0)) / k; for the SM20 preset also
    eps_free(P_max) <= 0.30 and 10 N <= F_s(0, 0.5 MPa) <= 20 N."""
    ps = np.linspace(m.p_th + 10e3, p_max, 8)
    for eps in (0.0, 0.05, 0.1):
        f = [static_force(m, eps, p) for p in ps]
        assert all(b > a for a, b in zip(f, f[1:])), f"F_s not rising with p at eps={eps}"
    free = [free_contraction(m, p) for p in ps]
    assert all(b >= a for a, b in zip(free, free[1:])), "free contraction not rising with p"
    eps_tl = (1.0 - 1.0 / (math.sqrt(3.0) * math.cos(m.beta0_deg * RAD))) / m.k
    assert free[-1] <= eps_tl, f"free contraction {free[-1]:.3f} above the Tondu-Lopez maximum {eps_tl:.3f}"
    if sm20:
        assert free[-1] <= 0.30, f"free contraction {free[-1]:.3f} at P_max above 0.30"
    for p, ef in zip(ps, free):
        e = np.linspace(0.0, ef, 8)
        f = [static_force(m, x, p) for x in e]
        assert all(b < a for a, b in zip(f, f[1:])), f"F_s not falling with eps at p={p / 1e3:.0f} kPa"
    if sm20:
        f0 = static_force(m, 0.0, 500e3)
        assert 10.0 <= f0 <= 20.0, f"blocked force {f0:.1f} N at 0.5 MPa outside 10-20 N"


# ------------------------------------------------------------------- 15. co-contraction stiffness
def check_cocontraction(P: SimParams, pressures_kpa=(50.0, 100.0, 200.0, 300.0), tau_test: float = 1e-3,
                        check: bool = True) -> None:
    """Equal pressures, G = 0: deflection under a test torque shrinks as the pressure rises."""
    P = with_joint(P, grav=0.0)
    sim = MuscleSim(fit_dt(P), check=check)
    defl = [abs(sim.equilibrium(p * 1e3, p * 1e3, tau_test) - sim.equilibrium(p * 1e3, p * 1e3))
            for p in sorted(pressures_kpa)]
    assert all(b < a * (1 - 1e-3) for a, b in zip(defl, defl[1:])), \
        f"deflections {np.round(np.array(defl) * DEG, 3)} deg do not shrink with pressure"


def nominal(preset: str) -> SimParams:
    return preset_params(preset)


# --------------------------------------------------------- 9. pressure-dependent hysteresis
def muscle_loop(P: SimParams, p_kpa: float, amp: float = 0.3, omega: float = 0.2) -> tuple[float, float]:
    """Flexor force loop at fixed pressure, with the joint driven kinematically (huge inertia,
    omega set to +-omega): returns (loop area in N m, stroke r * 2 amp in m)."""
    from collections import deque
    P = with_joint(P, inertia=1e3, k_j=0.0, b_j=0.0, tau_c=0.0, grav=0.0, theta_min=-3.0,
                   theta_max=3.0, k_x=0.0, tremor_sigma=0.0)
    sim = MuscleSim(P)
    p = p_kpa * 1e3
    sim.reset(-amp)
    sim.p = [p, 0.0]
    sim.hist = deque([(p, 0.0)], maxlen=64)
    m = P.muscles[0]
    xs, ts = [], []
    n = int(round(2 * amp / omega / 0.01))
    for cycle in range(2):
        for sign in (1.0, -1.0):
            sim.om = sign * omega
            for _ in range(n):
                sim.advance((p, 0.0), 0.01)
                sim.om = sign * omega
                if cycle == 1:
                    xs.append(-m.sign * m.r * sim.th)          # muscle length change
                    ts.append(sim.tensions()[0])
    x, t = np.array(xs), np.array(ts)
    area = 0.5 * abs(float(np.dot(x, np.roll(t, -1)) - np.dot(t, np.roll(x, -1))))
    return area, 2 * amp * m.r


def check_pressure_hysteresis(P: SimParams, pressures_kpa=(100.0, 200.0, 300.0)) -> None:
    """Muscle level: the force-loop area grows with p and is about 4 F_c(p) amplitude (+-15 %)."""
    from tracker_lite.envs.sim import friction_force
    areas = []
    for p in sorted(pressures_kpa):
        area, stroke = muscle_loop(P, p)
        expect = 2.0 * friction_force(P.muscles[0], p * 1e3) * stroke     # 4 F_c (stroke / 2)
        assert abs(area - expect) <= 0.15 * expect, f"force loop {area:.2e} vs 4 F_c A = {expect:.2e} at {p} kPa"
        areas.append(area)
    assert all(b > 1.05 * a for a, b in zip(areas, areas[1:])), f"force-loop area not rising with p: {areas}"
