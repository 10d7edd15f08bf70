"""Every property check must be able to fail: run each on a deliberately wrong model.

One test per property of test_sim_properties.py; each builds a broken variant (hysteresis
off, negative damping, no slew limit, no stops, ...) and expects the check's AssertionError.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import sim_checks as C
from test_sim_properties import (check_latency, check_mount_draw, check_participant_draw,
                                 check_remount_reading, check_saturation, check_zero_identity)
from tracker_lite.config import EnvConfig
from tracker_lite.envs import FingerEnv, make_env
from tracker_lite.envs.params import MountDraw, MuscleParams, apply_mount, draw_mount, draw_participant
from tracker_lite.envs.sim import Sensors

BANG = [(500.0, 0.0), (0.0, 500.0)] * 10


def broken(fn, *args, **kw):
    with pytest.raises(AssertionError):
        fn(*args, **kw)


def test_1_bounded_fails_with_negative_damping():
    P = C.with_joint(C.nominal("manip"), b_j=-0.02)
    broken(C.check_bounded, P, BANG, check=False)


def test_1_bounded_fails_without_stops():
    broken(C.check_bounded, C.with_joint(C.nominal("manip"), k_lim=0.0, b_lim=0.0), BANG)


class NoClipEnv(FingerEnv):
    """Forgets to clip: only NaN -> 0."""

    def clean_action(self, action):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        return np.where(np.isnan(a), 0.0, a)


def test_2_saturation_fails_without_clipping():
    P = C.nominal("finger")
    broken(check_saturation, lambda: NoClipEnv(P, p_limit_kpa=300.0, seed=0),
           [(450.0, -30.0), (480.0, 0.0), (400.0, 50.0)])


def test_3_zero_rest_fails_without_damping():
    P = C.with_muscles(C.with_joint(C.nominal("finger"), b_j=0.0, b_lim=0.0), c_v=0.0)
    broken(C.check_zero_rest, P, 40.0)


def test_4_dissipation_fails_with_negative_damping():
    broken(C.check_dissipation, C.with_joint(C.nominal("finger"), b_j=-1e-3), 30.0, 2.0, check=False)


def test_5_pressure_lag_fails_without_slew_limit():
    spec = C.nominal("manip").muscles[0]
    broken(C.check_pressure_lag, C.with_muscles(C.nominal("manip"), slew=1e12), 400.0, spec=spec)


def test_5_pressure_lag_fails_without_delay():
    spec = C.nominal("manip").muscles[0]
    broken(C.check_pressure_lag, C.with_muscles(C.nominal("manip"), t_delay=0.0), 100.0, spec=spec)


def test_5_pressure_lag_fails_with_wrong_time_constant():
    spec = C.nominal("finger").muscles[0]
    broken(C.check_pressure_lag, C.with_muscles(C.nominal("finger"), tau_up=0.08), 100.0, spec=spec)


def test_5_pressure_lag_fails_when_exhaust_is_faster():
    P = C.with_muscles(C.nominal("finger"), tau_up=0.06, tau_dn=0.02)
    broken(C.check_pressure_lag, P, 100.0)


def test_6_monotone_map_fails_with_extensor_on_the_flexor_side():
    P = C.nominal("finger")
    P = replace(P, muscles=(P.muscles[0], replace(P.muscles[1], sign=1.0)))
    broken(C.check_monotone_static, P, 50.0, [0.0, 100.0, 200.0])


def test_7_branch_monotonicity_fails_without_damping():
    # no joint damping, no viscous term, a fast valve: each 100 ms pressure step rings
    P = C.with_muscles(C.with_joint(C.nominal("finger"), b_j=0.0), c_v=0.0, tau_up=0.005, tau_dn=0.005)
    broken(C.check_branch_monotone, P)


def test_8_hysteresis_fails_with_hysteresis_off():
    broken(C.check_hysteresis, C.no_hysteresis(C.nominal("finger")), 10.0)


def test_8_area_monotone_fails_when_h_has_no_effect():
    # a pre-sliding length of 1 m: z never develops, so h cannot change the loop
    broken(C.check_area_monotone_in_h, C.with_muscles(C.nominal("finger"), delta=1.0), [0.0, 0.08, 0.15])


def test_9_pressure_hysteresis_fails_with_constant_friction():
    broken(C.check_pressure_hysteresis, C.with_muscles(C.nominal("finger"), h=0.0, f_c0=0.3))


class UnseededSensors(Sensors):
    def angle_deg(self, theta, period):
        self.rng = np.random.default_rng()          # fresh OS entropy: not reproducible
        return super().angle_deg(theta, period)


class SharedStreamSensors(Sensors):
    """Draws from the physics stream, and only when the noise is on."""

    def angle_deg(self, theta, period):
        if self.noise:
            self.env.sim.rng.normal(size=2)
        return super().angle_deg(theta, period)


def determinism_runs(patch, cfg, seed, acts):
    out = []
    for c in (cfg, cfg, replace(cfg, sensor_noise=False)):
        env = make_env(c, seed=seed)
        patch(env)
        env.reset(seed=seed)
        o, t = [], []
        for a in acts:
            obs, _, _, _, info = env.step(a)
            o.append(obs)
            t.append(info["true_angle_deg"])
        out.append((np.array(o), np.array(t)))
    return out


def check_determinism(patch, cfg, seed, acts):
    (o1, t1), (o2, t2), (_, t3) = determinism_runs(patch, cfg, seed, acts)
    assert np.array_equal(o1, o2), "same seed gave different observations"
    assert np.array_equal(t1, t3), "switching the sensor noise off changed the true state"


def test_10_determinism_check_passes_on_the_real_env():
    cfg = EnvConfig(preset="finger", participant="random4")      # random4 has tremor (process noise)
    check_determinism(lambda env: None, cfg, 1, [(100.0, 20.0)] * 8)


def test_10_determinism_fails_with_unseeded_sensor():
    def patch(env):
        env.sensors.__class__ = UnseededSensors
    broken(check_determinism, patch, EnvConfig(preset="finger"), 1, [(100.0, 20.0)] * 8)


def test_10_determinism_fails_with_shared_noise_stream():
    def patch(env):
        env.sensors.__class__ = SharedStreamSensors
        env.sensors.env = env
    cfg = EnvConfig(preset="finger", participant="random4")
    assert make_env(cfg).params.joints[0].tremor_sigma > 0
    broken(check_determinism, patch, cfg, 1, [(100.0, 20.0)] * 8)


def test_11_joint_limits_fail_without_stops():
    broken(C.check_joint_limits, C.with_joint(C.nominal("manip"), k_lim=0.0, b_lim=0.0))


def test_12_convergence_fails_above_the_bound():
    P = C.nominal("manip")
    broken(C.check_convergence, replace(P, dt=4 * P.dt), BANG[:10], check=False)


def test_13_mirror_fails_with_unequal_moment_arms():
    P = C.symmetric(C.nominal("manip"))
    P = replace(P, muscles=(replace(P.muscles[0], r=0.011), P.muscles[1]))
    broken(C.check_mirror, P, [(200.0, 50.0), (30.0, 300.0)] * 3)


def test_14_force_laws_fail_with_negative_rubber_stiffness():
    broken(C.check_force_laws, MuscleParams(k_el=-40.0))


def test_14_force_laws_fail_without_tondu_correction():
    broken(C.check_force_laws, MuscleParams(k=0.8))


def test_15_cocontraction_fails_when_force_ignores_strain():
    P = C.with_muscles(C.nominal("manip"), k=0.0)
    broken(C.check_cocontraction, P, check=False)


class WildRng:
    """A generator whose every draw is far in the tails."""

    def normal(self, loc=0.0, scale=1.0, size=None):
        return np.full(size, loc + 10 * scale) if size else loc + 10 * scale

    def uniform(self, low=0.0, high=1.0, size=None):
        v = high + (high - low)
        return np.full(size, v) if size else v


def test_16_range_checks_catch_unclipped_draws():
    check_mount_draw("finger", draw_mount("finger", WildRng()))              # clipped: fine
    broken(check_mount_draw, "finger", draw_mount("finger", WildRng(), clip=False))
    check_participant_draw("finger", draw_participant("finger", WildRng()))
    broken(check_participant_draw, "finger", draw_participant("finger", WildRng(), clip=False))


def test_16_identity_check_catches_a_leaky_mount():
    broken(check_zero_identity, lambda P, m: apply_mount(P, replace(m, gain=1.0 + 1e-9)))


def test_16_remount_check_catches_a_mount_not_applied():
    env = make_env(EnvConfig(preset="finger", sensor_noise=False), seed=0)
    env.reset()
    env.set_mount = lambda mount: None                                        # forgets to apply
    broken(check_remount_reading, env, 5)


def test_17_latency_check_fails_without_latency():
    P = C.nominal("finger")
    P = replace(P, sensor=replace(P.sensor, latency_s=0.0))
    env = FingerEnv(P, sensor_noise=False)
    env.reset()
    broken(check_latency, env, 0.020)


def test_zero_mount_is_exactly_zero():
    assert MountDraw.zero() == MountDraw()
