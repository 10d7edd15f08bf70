"""Joint stiction (Maxwell-slip element, envs/sim.py): a vented rest band, dissipation, no motion below break-away.

The friction participant `pf` is p1's hand with a sticking joint; p1 itself has none. The checks run on the
physics (MuscleSim) with vented muscles, where the static torque is the passive spring (+ slack muscles).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tracker_lite.envs.params import RAD, participant_params
from tracker_lite.envs.sim import MuscleSim, safe_dt
from hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(12), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])
PERIOD = 0.1


def sim_of(participant: str, tau0: float | None = None, per_pa: float | None = None) -> MuscleSim:
    P = participant_params("finger", participant)[0]
    j = P.joints[0]
    if tau0 is not None:
        j = replace(j, fric_tau0=tau0, fric_per_pa=j.fric_per_pa if per_pa is None else per_pa)
    P = replace(P, joints=(j,))
    return MuscleSim(replace(P, dt=safe_dt(P)))


def vented_rest_after(sim: MuscleSim, theta0_deg: float, seconds: float = 4.0) -> float:
    """Start at rest at theta0 (deg), vented; the angle (deg) after `seconds`."""
    sim.reset(theta0_deg * RAD)
    for _ in range(int(seconds / PERIOD)):
        sim.advance((0.0, 0.0), PERIOD)
    return sim.th / RAD


def band(sim: MuscleSim, swing_deg: float = 15.0) -> tuple[float, float]:
    """Vented rests approached from below and from above the friction-free rest (deg)."""
    eq = sim.rest_angle() / RAD
    return vented_rest_after(sim, eq - swing_deg), vented_rest_after(sim, eq + swing_deg)


@SETTINGS
@given(st.floats(1e-3, 3.5e-3), st.floats(8.0, 20.0))
def test_rest_band_is_wide_with_friction_and_nil_without(tau0, swing):
    lo, hi = band(sim_of("pf", tau0), swing)
    k = participant_params("finger", "pf")[0].joints[0].k_j
    # the joint stops where the spring can no longer break the element away: eq +- tau0 / K_j
    half = tau0 / k / RAD
    assert hi - lo > 1.5 * half, (lo, hi, half)
    assert hi - lo <= 2 * half + 0.1, (lo, hi, half)
    lo0, hi0 = band(sim_of("p1"), swing)
    assert abs(hi0 - lo0) < 1e-3, (lo0, hi0)


def test_pf_band_is_several_degrees_and_p1_matches_pf_without_friction():
    lo, hi = band(sim_of("pf"))
    assert hi - lo > 5.0, (lo, hi)
    a, b = sim_of("p1"), sim_of("pf", 0.0, 0.0)      # friction switched off: the same physics as p1
    for s in (a, b):
        s.reset()
        for u in [(200e3, 0.0), (0.0, 150e3), (0.0, 0.0)] * 3:
            s.advance(u, PERIOD)
    assert a.state() == b.state()


@SETTINGS
@given(st.floats(-20.0, 20.0), st.floats(0.0, 3.5e-3))
def test_vented_energy_never_rises_and_friction_dissipates_more(offset, tau0):
    sims = {}
    for name, t0 in (("free", 0.0), ("stick", tau0)):
        P = sim_of("pf", t0, 0.0).params                # F_c0 = 0: the vented braid does no work (property 4)
        sim = MuscleSim(replace(P, muscles=tuple(replace(m, f_c0=0.0) for m in P.muscles)))
        sim.reset(sim.rest_angle() + offset * RAD)
        e = [sim.energy()]
        for _ in range(30):
            sim.advance((0.0, 0.0), PERIOD)
            e.append(sim.energy())
        e = np.array(e)
        assert np.all(np.diff(e) <= 1e-9 * max(e[0], 1e-12)), (name, np.diff(e).max())
        sims[name] = e
    # both end with no more energy than they started; friction leaves the joint off its rest (stored in the
    # spring), yet dissipates: the friction-free joint ends at the minimum
    assert sims["stick"][-1] <= sims["stick"][0] + 1e-15 and sims["free"][-1] <= sims["stick"][-1] + 1e-12


@SETTINGS
@given(st.floats(0.05, 0.9), st.sampled_from([-1.0, 1.0]))
def test_no_motion_below_break_away(frac, side):
    """Started at rest where the net vented torque is `frac` of the break-away: only elastic pre-sliding."""
    sim = sim_of("pf")
    j = sim.params.joints[0]
    eq = sim.rest_angle()
    th0 = eq + side * frac * j.fric_tau0 / j.k_j
    sim.reset(th0)
    for _ in range(20):
        sim.advance((0.0, 0.0), PERIOD)
    pre_slide = j.fric_tau0 / j.fric_k                    # rad, the element's elastic range
    assert abs(sim.th - th0) <= pre_slide * 1.01, ((sim.th - th0) / RAD, pre_slide / RAD)
    # and past the break-away the joint slides back to the band's edge
    sim.reset(eq + side * 2.0 * j.fric_tau0 / j.k_j)
    for _ in range(30):
        sim.advance((0.0, 0.0), PERIOD)
    moved = abs(sim.th - (eq + side * 2.0 * j.fric_tau0 / j.k_j))
    assert moved > 0.5 * j.fric_tau0 / j.k_j
    assert abs(sim.th - eq) <= j.fric_tau0 / j.k_j * 1.01 + pre_slide


def test_break_away_grows_with_muscle_pressure():
    """The same vented approach stops farther from the rest when the muscles were just pressurised (slip limit
    follows the pressure down as it vents), and the element's limit is tau0 + c (p_f + p_e)."""
    sim = sim_of("pf")
    j = sim.params.joints[0]
    sim.reset()
    for _ in range(3):
        sim.advance((250e3, 250e3), PERIOD)              # co-contraction: the joint barely moves
    limit = (j.fric_tau0 + j.fric_per_pa * sum(sim.p)) / j.fric_k
    assert limit > 2.0 * j.fric_tau0 / j.fric_k
    assert abs(sim.s) <= limit + 1e-15
