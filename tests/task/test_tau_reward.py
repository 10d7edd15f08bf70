"""Hand-computed tau windows, reward and MSE."""
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.task.reward import mse, reward
from tracker_lite.task.tau import normalise_tau, tau_windows
from tracker_lite.task.trajectory import Trajectory

TASK = make_config().task


def two_joint_traj():
    # T = 3 rows, n = 2 joints
    ang = np.array([[0.0, 10.0], [1.0, 11.0], [2.0, 12.0]])
    vel = np.array([[0.0, 0.0], [10.0, 20.0], [30.0, 40.0]])
    return Trajectory("h", np.array([0.0, 0.1, 0.2]), ang, vel, ("a", "b"))


def test_tau_layout_and_padding_by_hand():
    tau = tau_windows(two_joint_traj(), lookahead=2)
    assert tau.shape == (3, 2 * 2 * 2) and tau.dtype == np.float64
    # row t: [angle(t+1) (a, b), vel(t+1) (a, b), angle(t+2), vel(t+2)]
    np.testing.assert_array_equal(tau[0], [1, 11, 10, 20, 2, 12, 30, 40])
    np.testing.assert_array_equal(tau[1], [2, 12, 30, 40, 2, 12, 0, 0])      # t+2 past the end: hold, zero vel
    np.testing.assert_array_equal(tau[2], [2, 12, 0, 0, 2, 12, 0, 0])


def test_tau_paper_lookahead_one_joint():
    t = Trajectory("o", np.arange(4) * 0.1, np.array([[5.0], [6.0], [7.0], [8.0]]),
                   np.array([[0.0], [10.0], [10.0], [10.0]]), ("mcp",))
    tau = tau_windows(t, 3)
    assert tau.shape == (4, 6)
    np.testing.assert_array_equal(tau[0], [6, 10, 7, 10, 8, 10])
    np.testing.assert_array_equal(tau[3], [8, 0, 8, 0, 8, 0])


def test_normalise_tau_uses_observation_scales():
    tau = tau_windows(two_joint_traj(), 3)
    cfg = make_config(overrides={"task.angle_scale_deg": "40", "task.velocity_scale_dps": "100"}).task
    z = normalise_tau(tau, cfg)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z[0, :4], [1 / 40, 11 / 40, 10 / 100, 20 / 100], rtol=1e-6)
    with pytest.raises(ValueError, match="multiple of 2\\*lookahead"):
        normalise_tau(np.zeros((2, 5)), cfg)


def test_reward_hand_computed():
    # one joint: error 20 deg -> (20/40)^2 = 0.25; velocities opposite -> 1/1000;
    # pressures 100 and 50 kPa = 1000 and 500 in 0.1 kPa -> (1000/50000)^2 + (500/50000)^2 = 4e-4 + 1e-4
    r = reward([30.0], [10.0], [5.0], [-2.0], [100.0, 50.0], TASK)
    assert r == pytest.approx(-(0.25 + 0.001 + 4e-4 + 1e-4))


def test_reward_same_direction_and_zero_velocity_no_penalty():
    assert reward([10.0], [10.0], [5.0], [2.0], [0.0, 0.0], TASK) == 0.0
    assert reward([10.0], [10.0], [0.0], [-2.0], [0.0, 0.0], TASK) == 0.0   # product 0 is not < 0


def test_reward_batched_shape_and_two_joints():
    ang = np.array([[[0.0, 40.0]], [[0.0, 0.0]]])        # (2, 1, 2)
    tgt = np.zeros((2, 1, 2))
    vel = np.array([[[1.0, -1.0]], [[0.0, 0.0]]])
    tv = np.array([[[-1.0, -1.0]], [[0.0, 0.0]]])
    p = np.zeros((2, 1, 4))
    r = reward(ang, tgt, vel, tv, p, TASK)
    assert r.shape == (2, 1)
    np.testing.assert_allclose(r[:, 0], [-(1.0 + 0.001), 0.0])


def test_mse_hand_computed():
    assert mse([1.0, 2.0, 3.0], [1.0, 0.0, 6.0]) == pytest.approx((0 + 4 + 9) / 3)
    with pytest.raises(ValueError):
        mse([1.0], [1.0, 2.0])


def test_reward_parts_sum_to_the_mean_reward():
    from tracker_lite.task.reward import reward_parts
    rng = np.random.default_rng(0)
    ang, tgt = rng.normal(20, 5, (50, 1)), rng.normal(20, 5, (50, 1))
    vel, tvel = rng.normal(0, 10, (50, 1)), rng.normal(0, 10, (50, 1))
    p = rng.uniform(0, 300, (50, 2))
    parts = reward_parts(ang, tgt, vel, tvel, p, TASK)
    assert sum(parts.values()) == pytest.approx(reward(ang, tgt, vel, tvel, p, TASK).mean())
    assert all(v <= 0 for v in parts.values())
    # 200 kPa on one muscle costs what a steady 1.6 deg error costs (the docstring's claim)
    one = reward_parts(np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), [[200.0, 0.0]], TASK)
    err = reward_parts(np.full((1, 1), 1.6), np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 1)), [[0.0, 0.0]], TASK)
    assert one["effort"] == pytest.approx(err["track"])


def test_error_parts_split_offset_noise_and_held_steps():
    from tracker_lite.task.reward import error_parts
    rng = np.random.default_rng(1)
    T = 20000
    target = np.where(np.arange(T) % 200 < 100, 10.0, 30.0)               # steps: held but at the jumps
    tvel = np.gradient(target, 0.1)
    steady = error_parts(target + 0.7, target, tvel)
    assert steady["offset2"] == pytest.approx(0.49) and steady["fast"] == pytest.approx(0.0)
    assert steady["held_bias"] == pytest.approx(0.7)
    noisy = error_parts(target + rng.normal(0, 0.5, T), target, tvel)
    assert noisy["fast"] == pytest.approx(0.25, rel=0.05) and noisy["offset2"] < 1e-3
    assert noisy["mse"] == pytest.approx(noisy["held"] + noisy["moving"])
    assert 0 < noisy["moving"] < 0.05 * noisy["mse"]                     # 2 steps in 100 move
    lag = np.concatenate([[target[0]], target[:-1]])                      # one step late: error only at jumps
    late = error_parts(lag, target, tvel)
    assert late["held"] == pytest.approx(0.0) and late["moving"] == pytest.approx(late["mse"])
    with pytest.raises(ValueError, match="at least 2"):
        error_parts([1.0], [1.0], [0.0])
