"""Hypothesis property tests of the simulator (muscle_sim.md section 7).

Numbers in the test names follow section 7; all 17 are here: 1 bounded state, 2 input
saturation, 3 zero pressure -> passive rest, 4 dissipation, 5 pressure lag, 6 monotone static
map, 7 branch monotonicity, 8 hysteresis loop (positive, nearly rate-independent, monotone in
h), 9 pressure-dependent hysteresis (muscle level only: the force loop under a kinematically
driven joint is about 4 F_c(p) A and grows with p), 10 determinism, 11 joint limits,
12 time-step convergence (and refusal above the bound), 13 mirror symmetry, 14 static force
laws, 15 co-contraction stiffening, 16 perturbation bookkeeping, 17 timing (ZOH, latency).
Each check lives in sim_checks.py (or below); test_sim_broken.py shows each can fail.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim_checks as C
from tracker_lite.config import EnvConfig
from tracker_lite.envs import make_env
from tracker_lite.envs.params import (HUMAN_RANGES, MANIP_RANGES, MOUNT_RANGES, MountDraw, MuscleParams,
                                      apply_mount, draw_mount, draw_participant, participant_params,
                                      streams)
from tracker_lite.envs.sim import MuscleSim, safe_dt, stability_bound
from hypothesis_profiles import examples

SETTINGS = settings(max_examples=examples(20), deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])

presets = st.sampled_from(["manip", "finger"])
participants = st.one_of(st.sampled_from(["nominal", "p1", "p2", "p3"]),
                         st.integers(0, 10_000).map(lambda n: f"random{n}"))
pressure = st.floats(0.0, 500.0, allow_nan=False)
actions = st.lists(st.tuples(pressure, pressure), min_size=5, max_size=30)


def params_of(preset: str, participant: str):
    P = participant_params(preset, participant)[0]
    return replace(P, dt=safe_dt(P))               # as make_env does


# 1 -------------------------------------------------------------------------------------
@SETTINGS
@given(presets, participants, actions)
def test_1_bounded_finite_state(preset, participant, acts):
    C.check_bounded(params_of(preset, participant), acts)


# 2 -------------------------------------------------------------------------------------
bad_cmd = st.one_of(pressure, st.floats(-1e6, 1e6), st.just(float("nan")), st.just(float("inf")),
                    st.just(float("-inf")))


@SETTINGS
@given(st.lists(st.tuples(bad_cmd, bad_cmd), min_size=3, max_size=12), st.integers(0, 2 ** 31))
def test_2_input_saturation_equals_preclipped(acts, seed):
    check_saturation(lambda: make_env(EnvConfig(preset="finger"), seed=seed), acts)


def check_saturation(factory, acts) -> None:
    """Out-of-range / non-finite commands give the same trajectory as the pre-clipped ones."""
    e1, e2 = factory(), factory()
    lim = e1.p_limit_kpa
    for a in acts:
        a = np.array(a, dtype=float)
        pre = np.clip(np.where(np.isnan(a), 0.0, a), 0.0, lim)
        o1, *_, i1 = e1.step(a)
        o2, *_, i2 = e2.step(pre)
        assert np.array_equal(o1, o2), "clipped and raw commands gave different observations"
        assert np.array_equal(i1["true_pressure_kpa"], i2["true_pressure_kpa"])
        assert np.all(i1["true_pressure_kpa"] <= lim + 1e-9)


# 3 -------------------------------------------------------------------------------------
@SETTINGS
@given(participants, st.floats(0.0, 40.0))
def test_3_zero_pressure_settles_at_passive_rest(participant, theta0):
    # HUMAN only: MANIP's bearing friction (tau_c / K_j ~ 19 deg) lets a vented rig stop anywhere.
    C.check_zero_rest(params_of("finger", participant), theta0)


# 4 -------------------------------------------------------------------------------------
@SETTINGS
@given(presets, participants, st.floats(-20.0, 40.0), st.floats(-10.0, 10.0))
def test_4_energy_dissipation(preset, participant, theta0, omega0):
    C.check_dissipation(params_of(preset, participant), theta0, omega0, secs=0.5)


# 5 -------------------------------------------------------------------------------------
@SETTINGS
@given(presets, st.floats(20.0, 500.0))
def test_5_pressure_lag(preset, u):
    C.check_pressure_lag(C.nominal(preset), u)


# 6 -------------------------------------------------------------------------------------
@settings(max_examples=examples(8), deadline=None)
@given(presets, participants, st.floats(0.0, 200.0))
def test_6_monotone_static_map(preset, participant, fixed):
    C.check_monotone_static(params_of(preset, participant), fixed, [0.0, 60.0, 120.0, 200.0, 300.0])


# 7 -------------------------------------------------------------------------------------
@settings(max_examples=examples(10), deadline=None)
@given(presets, participants, st.floats(0.0, 100.0))
def test_7_branch_monotonicity(preset, participant, pe):
    C.check_branch_monotone(params_of(preset, participant), pe)


# 8 -------------------------------------------------------------------------------------
@settings(max_examples=examples(5), deadline=None)
@given(st.sampled_from(["nominal", "p1", "p2", "p3"]), st.floats(10.0, 20.0))
def test_8_hysteresis_loop_positive_rate_independent(participant, period):
    C.check_hysteresis(params_of("finger", participant), period)


def test_8_area_monotone_in_h():
    C.check_area_monotone_in_h(C.nominal("finger"), [0.0, 0.04, 0.08, 0.15])


# 9 -------------------------------------------------------------------------------------
@settings(max_examples=examples(5), deadline=None)
@given(presets, participants)
def test_9_force_hysteresis_grows_with_pressure(preset, participant):
    C.check_pressure_hysteresis(params_of(preset, participant))


# 10 ------------------------------------------------------------------------------------
def run_env(cfg: EnvConfig, seed: int, acts):
    env = make_env(cfg, seed=seed)
    obs, info = env.reset(seed=seed)
    O, T = [obs], [info["true_angle_deg"]]
    for a in acts:
        obs, _, _, _, info = env.step(a)
        O.append(obs)
        T.append(np.concatenate([info["true_angle_deg"], info["true_pressure_kpa"]]))
    return np.array(O), np.array(T[1:])


@SETTINGS
@given(presets, participants, st.integers(0, 2 ** 31), actions)
def test_10_determinism(preset, participant, seed, acts):
    cfg = EnvConfig(preset=preset, participant=participant)
    o1, t1 = run_env(cfg, seed, acts)
    o2, t2 = run_env(cfg, seed, acts)
    assert np.array_equal(o1, o2) and np.array_equal(t1, t2), "same seed gave different runs"
    o3, t3 = run_env(cfg, seed + 1, acts)
    assert not np.array_equal(o1, o3), "a different seed gave identical noisy observations"
    _, t4 = run_env(replace(cfg, sensor_noise=False), seed, acts)
    assert np.array_equal(t1, t4), "switching the sensor noise off changed the true state"


# 11 ------------------------------------------------------------------------------------
@SETTINGS
@given(presets, participants)
def test_11_joint_limits(preset, participant):
    C.check_joint_limits(params_of(preset, participant))


# 12 ------------------------------------------------------------------------------------
@settings(max_examples=examples(15), deadline=None)
@given(presets, participants, st.lists(st.tuples(pressure, pressure), min_size=30, max_size=30))
def test_12_time_step_convergence(preset, participant, acts):
    C.check_convergence(params_of(preset, participant), acts)


@pytest.mark.parametrize("preset", ["manip", "finger"])
def test_12_dt_above_bound_is_refused(preset):
    P = C.nominal(preset)
    with pytest.raises(ValueError, match="stability bound"):
        MuscleSim(replace(P, dt=stability_bound(P) * 1.01))
    MuscleSim(replace(P, dt=stability_bound(P)))          # the bound itself is accepted


# 13 ------------------------------------------------------------------------------------
@SETTINGS
@given(presets, actions)
def test_13_mirror_symmetry(preset, acts):
    C.check_mirror(C.symmetric(C.nominal(preset)), acts)


# 14 ------------------------------------------------------------------------------------
@settings(max_examples=examples(25), deadline=None)
@given(st.floats(0.4, 0.8), st.floats(1.1, 1.6), st.floats(0.0, 40e3), st.floats(6.0, 25.0),
       st.floats(16.0, 22.0))
def test_14_static_force_laws(eta, k, p_th, k_el, beta):
    m = MuscleParams(eta=eta, k=k, p_th=p_th, k_el=k_el, beta0_deg=beta)
    C.check_force_laws(m, sm20=False)


def test_14_sm20_blocked_force():
    C.check_force_laws(MuscleParams())


# 15 ------------------------------------------------------------------------------------
@SETTINGS
@given(presets, participants)
def test_15_cocontraction_stiffening(preset, participant):
    C.check_cocontraction(params_of(preset, participant))


# 16 ------------------------------------------------------------------------------------
def in_range(x, lo_hi) -> bool:
    lo, hi = lo_hi
    return lo - 1e-12 <= x <= hi + 1e-12


def check_participant_draw(preset: str, d: dict) -> None:
    R = HUMAN_RANGES if preset == "finger" else MANIP_RANGES
    for k, v in d.items():
        if k in R:
            assert in_range(v, R[k]), f"participant draw {k}={v} outside {R[k]}"


def check_mount_draw(preset: str, m: MountDraw) -> None:
    R = MOUNT_RANGES[preset]
    for k in ("d_eps0", "r_mult", "h_mult"):
        for v in getattr(m, k):
            assert in_range(v, R[k]), f"mount {k}={v} outside {R[k]}"
    assert in_range(m.zero_deg, R["zero_deg"]) and in_range(m.gain, R["gain"]), "mount sensor draw out of range"


@SETTINGS
@given(presets, st.integers(0, 2 ** 31))
def test_16_draws_in_range_and_reproducible(preset, seed):
    d1 = draw_participant(preset, streams(seed)[0])
    d2 = draw_participant(preset, streams(seed)[0])
    assert d1 == d2
    check_participant_draw(preset, d1)
    m1 = draw_mount(preset, streams(seed)[1])
    assert m1 == draw_mount(preset, streams(seed)[1])
    check_mount_draw(preset, m1)
    P = participant_params(preset, f"random{seed}")[0]
    j = P.joints[0]
    R = HUMAN_RANGES if preset == "finger" else MANIP_RANGES
    assert in_range(j.inertia, R["inertia"]) and in_range(j.k_j, R["k_j"]) and in_range(j.grav, R["grav"])


def check_zero_identity(apply) -> None:
    for preset in ("manip", "finger"):
        for part in ("nominal", "p2", "random3"):
            P = participant_params(preset, part)[0]
            assert apply(P, MountDraw.zero()) == P, "a zero re-attachment changed the parameters"


def test_16_zero_reattachment_is_identity():
    check_zero_identity(apply_mount)
    acts = [(200.0, 50.0), (0.0, 250.0), (100.0, 100.0)] * 3
    a = run_env(EnvConfig(preset="finger"), 3, acts)
    env = make_env(EnvConfig(preset="finger"), seed=3)
    env.reattach(-1)
    b_obs = [env.reset(seed=3)[0]] + [env.step(x)[0] for x in acts]
    assert np.array_equal(a[0], np.array(b_obs))


def check_remount_reading(env, seed: int) -> None:
    """After a re-mount the reading is theta_n + g_s (theta - theta_n) + o_s (noise off, 0.1 deg rounding)."""
    m = env.reattach(seed)
    obs, _, _, _, info = env.step([0.0, 0.0])
    th = info["true_angle_deg"][0]
    s = env.params.sensor
    lat = s.latency_s
    assert abs(s.zero_deg - m.zero_deg) < 1e-12 and abs(s.gain - m.gain) < 1e-12, "mount not applied to the sensor"
    expect = m.gain * th + m.zero_deg
    moved = 1.5 * abs(info["true_velocity_dps"][0]) * lat * m.gain       # the reading is of t - latency
    assert abs(obs[0] - expect) <= 0.05 + moved + 1e-6, \
        f"reading {obs[0]:.2f} after re-mount, expected o_s + g_s theta = {expect:.2f}"


@settings(max_examples=examples(6), deadline=None)
@given(st.integers(0, 2 ** 31))
def test_16_remount_shift_is_sensor_zero_and_gain(seed):
    env = make_env(EnvConfig(preset="finger", sensor_noise=False), seed=0)
    env.reset()
    for _ in range(3):
        env.step([0.0, 0.0])
    check_remount_reading(env, seed)


# 17 ------------------------------------------------------------------------------------
@pytest.mark.parametrize("preset", ["manip", "finger"])
def test_17_zoh_exactly_one_period_of_substeps(preset):
    env = make_env(EnvConfig(preset=preset), seed=0)
    env.step([100.0, 0.0])
    assert env.sim.substeps == round(0.1 / env.params.dt)
    assert abs(env.sim.t - 0.1) < 1e-12


def check_latency(env, latency_s: float) -> None:
    """The glove reading at step k is the true angle at t_k - latency (step response)."""
    ref = MuscleSim(env.params)
    fine = []
    for k in range(5):
        obs, *_ = env.step([200.0, 0.0])
        u = tuple(env.quantise(np.array([200.0, 0.0])))
        for _ in range(10):
            ref.advance(u, 0.01)
            fine.append(ref.th * C.DEG)
        i = 10 * (k + 1) - 1 - int(round(latency_s / 0.01))
        assert abs(obs[0] - fine[i]) <= 0.05 + 1e-3, \
            f"step {k}: reading {obs[0]:.2f} is not the true angle {fine[i]:.2f} at t - {latency_s * 1e3:.0f} ms"


def test_17_glove_latency_lags_the_step_response():
    env = make_env(EnvConfig(preset="finger", sensor_noise=False), seed=0)
    env.reset()
    check_latency(env, 0.020)
