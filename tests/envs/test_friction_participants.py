"""The friction participants: rfric<N> (random<N>'s hand with a sticking joint and a lagging glove) and pf12.

Physical claims checked on the simulator itself (MuscleSim.static_torque and its integrator), not on the
parameter code that drew them: the vented rest band is as wide as drawn (0.5 .. 15 deg), the joint stays put
inside it and slides back to it from outside, the glove reads the angle of t - latency, and without its
friction and lag an rfric<N> is exactly random<N>.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tracker_lite.config import EnvConfig
from tracker_lite.envs import make_env
from tracker_lite.envs.params import FRICTION_RANGES, RAD, participant_params
from tracker_lite.envs.sim import MuscleSim, safe_dt
from hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(10), deadline=None, suppress_health_check=[HealthCheck.too_slow])
PERIOD = 0.1


def static_band(sim: MuscleSim) -> tuple[float, float]:
    """Edges (rad) of the vented rest band by the simulator's own static torque: where it is +-tau0."""
    j = sim.params.joints[0]

    def solve(target):
        a, b = j.theta_min - 1.0, j.theta_max + 1.0
        for _ in range(80):
            mid = 0.5 * (a + b)
            a, b = (mid, b) if sim.static_torque(mid, 0.0, 0.0) > target else (a, mid)
        return 0.5 * (a + b)
    return solve(j.fric_tau0), solve(-j.fric_tau0)


def sim_of(name: str) -> MuscleSim:
    """The participant's physics without its tremor torque (process noise that would creep a joint at the edge)."""
    P = participant_params("finger", name)[0]
    P = replace(P, joints=(replace(P.joints[0], tremor_sigma=0.0),))
    return MuscleSim(replace(P, dt=safe_dt(P)))


def rest_after(sim: MuscleSim, theta: float, seconds: float = 3.0) -> float:
    sim.reset(theta)
    for _ in range(int(seconds / PERIOD)):
        sim.advance((0.0, 0.0), PERIOD)
    return sim.th


@SETTINGS
@given(st.integers(0, 10 ** 6))
def test_rfric_band_is_as_drawn_and_in_range(n):
    name = f"rfric{n}"
    P, draw = participant_params("finger", name)
    sim = MuscleSim(replace(P, dt=safe_dt(P)))
    lo, hi = static_band(sim)
    width = (hi - lo) / RAD
    b_lo, b_hi = FRICTION_RANGES["band_deg"]
    assert b_lo <= draw["band_deg"] <= b_hi
    assert abs(width - draw["band_deg"]) <= 0.01 * draw["band_deg"], (width, draw["band_deg"])
    assert b_lo * 0.99 <= width <= b_hi * 1.01
    lat_lo, lat_hi = FRICTION_RANGES["latency_s"]
    assert lat_lo <= P.sensor.latency_s <= lat_hi < PERIOD


@SETTINGS
@given(st.integers(0, 10 ** 6), st.sampled_from([0, 1]))
def test_rfric_joint_stays_inside_its_band_and_slides_back_from_outside(n, side):
    sim = sim_of(f"rfric{n}")
    j = sim.params.joints[0]
    edges = static_band(sim)
    w = edges[1] - edges[0]
    pre = j.fric_tau0 / j.fric_k                              # elastic pre-sliding of the element (rad)
    inward = 1.0 if side == 0 else -1.0
    inside = edges[side] + inward * 0.1 * w
    assert abs(rest_after(sim, inside) - inside) <= pre * 1.01 + 1e-9
    outside = edges[side] - inward * (0.3 * w + 1.0 * RAD)
    end = rest_after(sim, outside)
    assert abs(end - outside) > 0.5 * (0.3 * w + 1.0 * RAD)
    # a stretched vented muscle's braid friction (F_c0 at its moment arm) holds the joint a little further out
    braid = sum(m.r * m.f_c0 for m in sim.params.muscles) / j.k_j
    assert edges[0] - pre - braid <= end <= edges[1] + pre + braid, (end / RAD, edges[0] / RAD, edges[1] / RAD)


def test_pf12_band_is_12_deg_and_pf_keeps_its_own():
    lo, hi = static_band(sim_of("pf12"))
    assert abs((hi - lo) / RAD - 12.0) < 0.05
    lo, hi = static_band(sim_of("pf"))
    assert 6.0 < (hi - lo) / RAD < 7.0
    a, b = participant_params("finger", "pf12")[0], participant_params("finger", "pf")[0]
    assert replace(a.joints[0], fric_tau0=b.joints[0].fric_tau0) == b.joints[0]   # the same hand otherwise


@settings(max_examples=examples(20), deadline=None)
@given(st.integers(0, 10 ** 6))
def test_rfric_without_friction_and_lag_is_random_n(n):
    a = participant_params("finger", f"rfric{n}")[0]
    b = participant_params("finger", f"random{n}")[0]
    a = replace(a, participant=b.participant, sensor=replace(a.sensor, latency_s=b.sensor.latency_s),
                joints=(replace(a.joints[0], fric_tau0=0.0, fric_per_pa=0.0),))
    assert a == b


def test_random_n_keeps_the_plants_the_tables_quote():
    P = participant_params("finger", "random101")[0]
    assert P.joints[0].k_j == 0.05 and P.joints[0].fric_tau0 == 0.0 and P.sensor.latency_s == 0.020
    assert P.muscles[0].eta == pytest.approx(0.541133093840797, abs=1e-15)
    P = participant_params("finger", "random505")[0]
    assert P.joints[0].theta_r == pytest.approx(0.5949282989242108, abs=1e-15)


@pytest.mark.parametrize("name", ["rfric3", "rfric4"])
def test_rfric_glove_reads_the_angle_of_t_minus_its_latency(name):
    env = make_env(EnvConfig(preset="finger", participant=name, sensor_noise=False), seed=0)
    env.reset()
    lat = env.params.sensor.latency_s
    assert lat > 0.025
    ref = MuscleSim(env.params)
    lagged = []
    for _ in range(5):
        obs, *_ = env.step([200.0, 0.0])
        u = tuple(env.quantise(np.array([200.0, 0.0])))
        ref.advance(u, PERIOD - lat)
        at_sample = ref.th / RAD
        ref.advance(u, lat)
        assert abs(obs[0] - at_sample) <= 0.05 + 0.03, (obs[0], at_sample)   # 0.1 deg rounding + integration
        lagged.append(abs(ref.th / RAD - at_sample))
    assert max(lagged) > 0.3            # the lag is visible: the joint moved after the sample


def test_rfric_exists_on_the_finger_preset_only():
    with pytest.raises(ValueError, match="finger preset only"):
        participant_params("manip", "rfric3")
