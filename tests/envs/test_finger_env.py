"""The env contract other parts code against."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracker_lite.config import EnvConfig, make_config
from tracker_lite.envs import FingerEnv, make_env
from tracker_lite.envs.params import participant_params


@pytest.fixture(params=["manip", "finger"])
def env(request):
    return make_env(EnvConfig(preset=request.param), seed=0)


def test_shapes_spaces_and_constants(env):
    assert env.n_joints == 1 and env.n_muscles == 2
    assert env.period_s == 0.1 and env.p_limit_kpa == 300.0
    o, a = env.observation_space, env.action_space
    assert o.shape == (4,) and a.shape == (2,)
    assert o.units == ("deg", "deg/s", "kPa", "kPa") and a.units == ("kPa", "kPa")
    assert np.all(a.low == 0.0) and np.all(a.high == 300.0)
    assert len(o.names) == 4 and "flexor" in a.names[0]


def test_reset_starts_settled_and_vented(env):
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float64 and obs.shape == (4,)
    assert obs[1] == 0.0, "velocity at reset must be 0 (no previous reading)"
    assert np.all(info["true_pressure_kpa"] == 0.0) and info["t_s"] == 0.0
    assert info["true_velocity_dps"][0] == 0.0
    assert "params" in info and info["params"]["preset"] == env.params.preset
    assert env.observation_space.contains(obs)
    # passive rest: holding zero for a second barely moves the joint
    th0 = info["true_angle_deg"][0]
    for _ in range(10):
        _, r, term, trunc, info = env.step([0.0, 0.0])
        assert r == 0.0 and term is False and trunc is False
    assert abs(info["true_angle_deg"][0] - th0) < 0.05


def test_step_info_and_velocity_is_difference_of_measured_angles(env):
    prev, _ = env.reset(seed=1)
    for a in ([250.0, 0.0], [250.0, 0.0], [0.0, 200.0], [50.0, 50.0]):
        obs, _, _, _, info = env.step(a)
        assert set(info) >= {"true_angle_deg", "true_velocity_dps", "true_pressure_kpa", "t_s"}
        assert info["true_angle_deg"].shape == (1,) and info["true_pressure_kpa"].shape == (2,)
        assert obs[1] == pytest.approx((obs[0] - prev[0]) / 0.1, abs=1e-9)
        prev = obs
    assert info["t_s"] == pytest.approx(0.4)


def test_actions_moved_the_joint_the_right_way(env):
    env.reset(seed=0)
    for _ in range(15):
        _, _, _, _, i1 = env.step([250.0, 0.0])
    for _ in range(15):
        _, _, _, _, i2 = env.step([0.0, 250.0])
    assert i1["true_angle_deg"][0] > 30.0 and i2["true_angle_deg"][0] < -3.0


def test_nan_and_out_of_range_actions_are_clipped(env):
    env.reset(seed=0)
    _, _, _, _, info = env.step([float("nan"), 1e9])
    assert np.all(info["command_kpa"] == [0.0, pytest.approx(300.0, abs=2.0)])
    assert info["command_kpa"][1] <= 300.0
    with pytest.raises(ValueError, match="shape"):
        env.step([1.0, 2.0, 3.0])


def test_angle_and_reachable_ranges():
    m = make_env(EnvConfig(preset="manip"), seed=0)
    f = make_env(EnvConfig(preset="finger"), seed=0)
    assert m.angle_range_deg == (-25.0, 40.0) and f.angle_range_deg == (0.0, 40.0)
    lo, hi = m.reachable_range_deg()
    assert lo < -25.0 and hi > 40.0
    lo, hi = f.reachable_range_deg()
    assert lo < 0.0 and 40.0 < hi < 50.0
    lo2, hi2 = f.reachable_range_deg(100.0)
    assert lo < lo2 and hi2 < hi


def test_p_limit_and_period_from_config():
    env = make_env(EnvConfig(preset="finger", p_limit_kpa=150.0), seed=0)
    assert env.p_limit_kpa == 150.0 and env.action_space.high[0] == 150.0
    _, _, _, _, info = env.step([400.0, 400.0])
    assert np.all(info["command_kpa"] <= 150.0)
    cfg = make_config("finger")
    env = make_env(cfg.env, seed=0)
    assert env.params.preset == "finger" and env.params.participant == "p1"
    assert make_env(cfg, seed=0).params == env.params          # a whole Config is accepted too
    with pytest.raises(TypeError, match="EnvConfig"):
        make_env({"preset": "finger"})


@pytest.mark.parametrize("participant", ["p1", "p2", "p3", "random7"])
def test_participants_differ_and_are_recorded(participant):
    env = make_env(EnvConfig(preset="finger", participant=participant), seed=0)
    _, info = env.reset()
    nominal = participant_params("finger", "nominal")[0]
    assert env.params.joints != nominal.joints
    assert info["participant_draw"], "the participant draw must be recorded in the reset info"
    assert participant_params("finger", participant) == participant_params("finger", participant)


def test_unknown_participant_and_preset_are_refused():
    with pytest.raises(ValueError, match="participant"):
        make_env(EnvConfig(preset="finger", participant="bob"))
    with pytest.raises(ValueError, match="preset"):
        participant_params("arm", "nominal")


def test_reattach_changes_mount_in_place_and_from_config():
    env = make_env(EnvConfig(preset="finger"), seed=0)
    before = env.params
    m = env.reattach(11)
    assert env.params != before and env.params.sensor.zero_deg == m.zero_deg
    assert env.reattach(11) == m, "the same seed must give the same re-attachment"
    env.reattach(-1)
    assert env.params == before
    env2 = make_env(EnvConfig(preset="finger", reattach_seed=11), seed=0)
    assert env2.params == replace(env.params, sensor=env2.params.sensor, muscles=env2.params.muscles)
    assert env2.params.sensor.zero_deg == m.zero_deg


def test_reset_options():
    env = make_env(EnvConfig(preset="finger", sensor_noise=False), seed=0)
    _, info = env.reset(options={"theta0_deg": 35.0})
    assert info["true_angle_deg"][0] == pytest.approx(35.0)
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"bogus": 1})


def test_interfaces_name_n_by_m_and_refuse_it_in_the_kernel():
    P = participant_params("manip", "nominal")[0]
    P3 = replace(P, muscles=P.muscles + (P.muscles[0],))
    with pytest.raises(NotImplementedError, match="1 joint and 2 muscles"):
        FingerEnv(P3)


def test_bad_limit_refused():
    P = participant_params("manip", "nominal")[0]
    with pytest.raises(ValueError, match="p_limit_kpa"):
        FingerEnv(P, p_limit_kpa=900.0)
