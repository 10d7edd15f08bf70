"""The index convention of TrackingEnv and run_episode, checked on a hand-computed example."""
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.run.driver import run_episode
from tracker_lite.task.reward import reward
from tracker_lite.task.trajectory import Trajectory, from_angles

TASK = make_config().task


class Recorder:
    """A controller that records what it saw and sends a fixed action."""

    def __init__(self, action=(10.0, 0.0)):
        self.seen, self.action, self.resets = [], np.array(action), 0

    def reset(self):
        self.resets += 1

    def act(self, obs, tau_raw):
        self.seen.append((np.array(obs), np.array(tau_raw)))
        return self.action


def traj4():
    return from_angles("four", np.array([0.0, 1.0, 3.0, 6.0]))


def test_reset_and_step_index_convention(fake_env):
    env = TrackingEnv(fake_env, TASK)
    tr = traj4()
    obs, info = env.reset(options={"trajectory": tr})
    # tau_0 covers targets 1..3: angles 1, 3, 6 with velocities 10, 20, 30 deg/s
    np.testing.assert_allclose(info["tau"], [1, 10, 3, 20, 6, 30])
    assert info["target_deg"][0] == 0.0 and env.n_steps == 3
    obs1, r1, term, trunc, info1 = env.step([10.0, 0.0])
    # FakeEnv: theta_1 = 0 + 0.5 * (0.2 * 10 - 0) = 1.0; reward scored against target_1 = 1.0
    assert obs1[0] == pytest.approx(1.0)
    assert r1 == pytest.approx(float(reward([1.0], [1.0], [10.0], [10.0], [10.0, 0.0], TASK)))
    assert not term and not trunc
    np.testing.assert_allclose(info1["tau"], [3, 20, 6, 30, 6, 0])            # tau_1, padded at the end
    assert info1["target_deg"][0] == 1.0 and info1["true_angle_deg"][0] == pytest.approx(1.0)
    env.step([10.0, 0.0])
    *_, trunc3, info3 = env.step([10.0, 0.0])
    assert trunc3 and info3["step"] == 3                                      # T-1 = 3 steps
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step([0.0, 0.0])


def test_run_episode_log_rows_and_mse(fake_env):
    env = TrackingEnv(fake_env, TASK)
    ctrl = Recorder()
    log = run_episode(env, ctrl, traj4())
    assert ctrl.resets == 1 and len(ctrl.seen) == 3 and log.n_steps == 4
    np.testing.assert_allclose(ctrl.seen[0][1][:2], [1, 10])                  # a_0 chosen with tau_0
    theta = [0.0]
    for _ in range(3):
        theta.append(theta[-1] + 0.5 * (2.0 - theta[-1]))                    # 1, 1.5, 1.75
    np.testing.assert_allclose(log.angle_deg[:, 0], theta)
    np.testing.assert_allclose(log.target_deg[:, 0], [0, 1, 3, 6])
    assert np.isnan(log.reward[0]) and np.isfinite(log.reward[1:]).all()
    assert np.isnan(log.command_kpa[-1]).all() and (log.command_kpa[:-1, 0] == 10).all()
    # MSE over steps 1..3 only: (0^2 + 1.5^2 + 4.25^2) / 3
    assert log.mse == pytest.approx((0 + 1.5 ** 2 + 4.25 ** 2) / 3)
    np.testing.assert_allclose(log.true_angle_deg[:, 0], theta)


def test_reset_without_trajectory_picks_from_set_and_checks_joints(fake_env):
    env = TrackingEnv(fake_env, TASK)
    with pytest.raises(ValueError, match="needs options"):
        env.reset()
    env2 = TrackingEnv(fake_env, TASK, trajectories=[traj4()])
    _, info = env2.reset(seed=1)
    assert info["target_deg"][0] == 0.0
    two = Trajectory("two", np.array([0.0, 0.1]), np.zeros((2, 2)), np.zeros((2, 2)), ("a", "b"))
    with pytest.raises(ValueError, match="2 joint"):
        env.reset(options={"trajectory": two})


def test_pid_tracks_on_fake_plant(fake_env):
    from tracker_lite.control.pid import PIDController, PIDGains
    env = TrackingEnv(fake_env, TASK)
    tr = from_angles("flat", np.full(60, 10.0))
    pid = PIDController(PIDGains(kp=2.0, ki=10.0, kd=0.0, kff=5.0, floor_kpa=10.0), 1, 2, 300.0)
    log = run_episode(env, pid, tr)
    assert abs(log.angle_deg[-1, 0] - 10.0) < 0.2 and log.mse < 20


class Clamp:
    """An env wrapper that applies at most 5 kPa per muscle and says so, as the safety supervisor does."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, seed=None, options=None):
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        applied = np.minimum(np.asarray(action, np.float64), 5.0)
        obs, r, term, trunc, info = self.env.step(applied)
        info = dict(info, action_applied_kpa=applied)
        return obs, r, term, trunc, info


class Rows(list):
    def add(self, row):
        self.append(row)


def test_replay_rows_hold_the_applied_action_and_the_log_the_requested_one(fake_env):
    env = TrackingEnv(Clamp(fake_env), TASK)
    rows = Rows()
    log = run_episode(env, Recorder((10.0, 0.0)), traj4(), replay=rows, p_limit_kpa=20.0)
    assert len(rows) == 4 and rows[0]["is_first"] and rows[-1]["is_last"] and not rows[1]["is_last"]
    np.testing.assert_array_equal(rows[0]["action"], [0.0, 0.0])               # nothing led to obs_0
    for row in rows[1:]:
        np.testing.assert_allclose(row["action"], [5.0 / 20.0 * 2 - 1, -1.0])    # 5 kPa applied, not the 10 asked
    np.testing.assert_allclose(log.command_kpa[:3, 0], 10.0)                   # the log keeps what was asked
    with pytest.raises(ValueError, match="p_limit_kpa"):
        run_episode(env, Recorder(), traj4(), replay=rows)


def test_after_step_can_stop_an_episode(fake_env):
    env = TrackingEnv(fake_env, TASK)
    calls = []
    log = run_episode(env, Recorder(), traj4(), after_step=lambda: calls.append(1) or len(calls) < 2)
    assert len(calls) == 2 and log.steps_completed == 2 and log.stopped_by == "stop" and log.planned_steps == 3
    full = run_episode(env, Recorder(), traj4(), after_step=lambda: True)
    assert full.stopped_by is None and full.steps_completed == 3
