"""PID: antagonistic mapping, clamping, anti-windup, gains files and the controller registry."""
import json

import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.control import find_gains, load_gains
from tracker_lite.run.controllers import CONTROLLERS, build_controller
from tracker_lite.control.pid import PIDController, PIDGains
from tracker_lite.control.tune import zn_classic


def obs(angle, vel=0.0):
    return np.array([angle, vel, 0.0, 0.0])


def tau(target):
    return np.array([target, 0.0, target, 0.0, target, 0.0])


def test_p_only_maps_sign_to_flexor_or_extensor():
    pid = PIDController(PIDGains(kp=2.0, ki=0.0, kd=0.0, floor_kpa=10.0), 1, 2, 300.0)
    np.testing.assert_allclose(pid.act(obs(0.0), tau(5.0)), [20.0, 10.0])      # +10 kPa effort: flexor
    np.testing.assert_allclose(pid.act(obs(0.0), tau(-5.0)), [10.0, 20.0])     # negative: extensor
    np.testing.assert_allclose(pid.act(obs(3.0), tau(3.0)), [10.0, 10.0])      # on target: the floor only


def test_uses_first_target_of_tau_not_later_ones():
    pid = PIDController(PIDGains(kp=1.0, ki=0.0, kd=0.0, floor_kpa=0.0), 1, 2, 300.0)
    out = pid.act(obs(0.0), np.array([4.0, 0.0, 100.0, 0.0, -100.0, 0.0]))
    np.testing.assert_allclose(out, [4.0, 0.0])


def test_output_clamped_to_pressure_limits():
    pid = PIDController(PIDGains(kp=1000.0, ki=0.0, kd=0.0, floor_kpa=20.0), 1, 2, np.array([150.0, 100.0]))
    np.testing.assert_allclose(pid.act(obs(0.0), tau(30.0)), [150.0, 20.0])
    np.testing.assert_allclose(pid.act(obs(0.0), tau(-30.0)), [20.0, 100.0])
    big_floor = PIDController(PIDGains(kp=0.0, ki=0.0, kd=0.0, floor_kpa=400.0), 1, 2, 300.0)
    np.testing.assert_allclose(big_floor.act(obs(0.0), tau(0.0)), [300.0, 300.0])


def test_integral_accumulates_hand_computed():
    pid = PIDController(PIDGains(kp=0.0, ki=10.0, kd=0.0, floor_kpa=0.0), 1, 2, 300.0, period_s=0.1)
    outs = [pid.act(obs(0.0), tau(2.0))[0] for _ in range(3)]
    np.testing.assert_allclose(outs, [2.0, 4.0, 6.0])                         # ki * sum(e dt) = 10 * 0.2 k


def test_anti_windup_integral_does_not_grow_while_saturated():
    g = PIDGains(kp=1.0, ki=50.0, kd=0.0, floor_kpa=0.0)
    pid = PIDController(g, 1, 2, 100.0)
    for _ in range(200):                                                       # a target it cannot reach
        u = pid.act(obs(0.0), tau(40.0))
    assert u[0] == pytest.approx(100.0)
    # integration stopped once the output saturated: kp e + ki I sits at the 100 kPa limit
    assert g.kp * 40.0 + g.ki * pid.integral[0] == pytest.approx(100.0, abs=g.ki * 40.0 * 0.1)
    # A target just below the angle: the flexor leaves the limit at once. A wound-up integral
    # (ki * sum(e dt) = 50 * 40 * 0.1 * 200 = 40000 kPa) would hold it at 100 kPa for hundreds of steps.
    first = pid.act(obs(10.0), tau(9.0))
    assert first[0] < 100.0 - 5.0


def test_integral_term_limited_to_effort_range():
    g = PIDGains(kp=0.0, ki=50.0, kd=0.0, floor_kpa=20.0)
    pid = PIDController(g, 1, 2, 120.0)
    for _ in range(100):
        pid.act(obs(0.0), tau(-40.0))
    assert g.ki * pid.integral[0] >= -(120.0 - 20.0) - 1e-9


def test_derivative_on_measurement_no_kick_on_target_step():
    pid = PIDController(PIDGains(kp=0.0, ki=0.0, kd=1.0, floor_kpa=0.0, d_filter=0.0), 1, 2, 300.0)
    pid.act(obs(0.0), tau(0.0))
    np.testing.assert_allclose(pid.act(obs(0.0), tau(30.0)), [0.0, 0.0])       # target jumps: no kick
    np.testing.assert_allclose(pid.act(obs(1.0), tau(30.0)), [0.0, 10.0])      # moving up 10 deg/s: brake


def test_reset_clears_state():
    pid = PIDController(PIDGains(kp=0.0, ki=10.0, kd=0.0, floor_kpa=0.0), 1, 2, 300.0)
    first = pid.act(obs(0.0), tau(2.0))
    pid.act(obs(0.0), tau(2.0))
    pid.reset()
    np.testing.assert_allclose(pid.act(obs(0.0), tau(2.0)), first)


def test_two_joints_four_muscles_and_bad_sizes():
    pid = PIDController(PIDGains(kp=1.0, ki=0.0, kd=0.0, floor_kpa=0.0), 2, 4, 300.0)
    o = np.array([0.0, 0.0, 0, 0, 0, 0, 0, 0])
    out = pid.act(o, np.array([3.0, -2.0, 0.0, 0.0]))
    np.testing.assert_allclose(out, [3.0, 0.0, 0.0, 2.0])
    with pytest.raises(ValueError, match="n_muscles = 2 n_joints"):
        PIDController(PIDGains(), 1, 3, 300.0)


def test_gains_validation_and_round_trip(tmp_path):
    with pytest.raises(ValueError, match="not finite"):
        PIDGains(kp=float("nan"))
    with pytest.raises(ValueError, match="unknown PID gain keys"):
        PIDGains.from_dict({"kp": 1.0, "kq": 2.0})
    g = PIDGains(kp=1.5, ki=2.5)
    p = tmp_path / "pid_gains.json"
    p.write_text(json.dumps({"gains": g.to_dict(), "zn_gains": PIDGains(kp=9.0).to_dict()}))
    assert load_gains(p) == g and load_gains(p, "zn_gains").kp == 9.0
    cfg = make_config()
    assert find_gains(cfg, tmp_path)[0] == g
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "pid_gains.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a valid PID gains file"):
        find_gains(cfg, tmp_path / "bad")


def test_registry_builds_pid_and_rejects_unknown(tmp_path):
    cfg = make_config()
    assert {"pid", "pid-zn"} <= set(CONTROLLERS)
    c = build_controller("pid", cfg)
    assert c.act(obs(0.0), tau(0.0)).shape == (2,)
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        build_controller("nope", cfg)


def test_zn_classic_rule():
    g = zn_classic(10.0, 0.4)
    assert g == pytest.approx({"kp": 6.0, "ki": 6.0 / 0.2, "kd": 6.0 * 0.05})
