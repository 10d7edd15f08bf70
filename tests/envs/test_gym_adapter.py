"""The gymnasium task env: registered ids, check_env clean, the paper's reward, truncation at the trajectory's end."""
from __future__ import annotations

import importlib
import warnings

import numpy as np
import pytest

IDS = ("tracker_lite/Finger-v0", "tracker_lite/Manip-v0")


def test_module_imports_without_gymnasium():
    mod = importlib.import_module("tracker_lite.envs.gym_adapter")
    assert hasattr(mod, "make_gym_env") and hasattr(mod, "register_envs")


@pytest.fixture(scope="module")
def gym():
    gymnasium = pytest.importorskip("gymnasium")
    importlib.import_module("tracker_lite.envs.gym_adapter")          # registers the ids
    return gymnasium


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_check_env_is_clean(gym, env_id, render_mode):
    from gymnasium.utils.env_checker import check_env
    with warnings.catch_warnings():
        warnings.simplefilter("error")                                # any checker warning fails the test
        env = gym.make(env_id, render_mode=render_mode)
        assert env.spec.id == env_id and env.unwrapped.render_mode == render_mode
        check_env(env.unwrapped)
        env.reset(seed=3)
        frame = env.render()
    if render_mode is None:
        assert frame is None
    else:
        assert frame.shape == (160, 320, 3) and frame.dtype == np.uint8
        red = (frame[..., 0] > 200) & (frame[..., 1] < 60)
        assert red.any()                                              # the measured angle is drawn


def test_random_rollout_two_episodes_with_episode_statistics(gym):
    from gymnasium.wrappers import RecordEpisodeStatistics

    from tracker_lite.config import make_config
    from tracker_lite.task.reward import reward
    task = make_config("finger").task
    env = RecordEpisodeStatistics(gym.make("tracker_lite/Finger-v0"))
    env.action_space.seed(0)
    returns, lengths = [], []
    obs, info = env.reset(seed=0)
    for _ in range(2):
        total, steps, done = 0.0, 0, False
        while not done:
            obs, r, terminated, truncated, info = env.step(env.action_space.sample())
            assert not terminated
            # the paper's reward of this observation against this step's target: obs = (angle, vel, p, p, tau)
            expect = reward(obs[:1], info["target_deg"], obs[1:2], info["target_dps"], obs[2:4], task)
            assert r == pytest.approx(float(expect), rel=1e-5, abs=1e-6)
            total, steps, done = total + r, steps + 1, truncated
        assert steps == env.unwrapped.task.n_steps == 200          # truncated at the trajectory's last step
        returns.append(float(info["episode"]["r"]))
        lengths.append(int(info["episode"]["l"]))
        assert returns[-1] == pytest.approx(total, rel=1e-5)
        obs, info = env.reset()
    assert lengths == [200, 200]
    assert all(r < 0 for r in returns) and returns[0] != returns[1]   # non-zero; two different draws
    assert env.observation_space.contains(obs)


def test_options_choose_the_trajectory_and_seeds_repeat(gym):
    env = gym.make("tracker_lite.envs.gym_adapter:tracker_lite/Finger-v0")   # the module: form imports it
    u = env.unwrapped
    obs, info = env.reset(seed=4, options={"trajectory": "slow.csv"})    # a shipped file by name
    assert u.task.trajectory.name == "slow" and u.task.n_steps == u.task.trajectory.n_steps - 1
    np.testing.assert_allclose(obs[4:], info["tau"].astype(np.float32))   # tau_t closes the observation
    drawn = u.targets[3]
    env.reset(options={"trajectory": drawn})
    assert u.task.trajectory is drawn
    a, _ = env.reset(seed=11)
    name = u.task.trajectory.name
    b, _ = env.reset(seed=11)
    assert u.task.trajectory.name == name and name.startswith("train_")
    np.testing.assert_array_equal(a, b)
    with pytest.raises(TypeError, match="Trajectory or a CSV path"):
        env.reset(options={"trajectory": 3})


def test_make_gym_env_takes_a_render_mode_and_old_style_config(gym):
    from tracker_lite.config import EnvConfig
    from tracker_lite.envs.gym_adapter import make_gym_env
    env = make_gym_env(EnvConfig(preset="manip"), seed=0, render_mode="rgb_array")
    assert isinstance(env, gym.Env) and env.cfg.env.preset == "manip"
    assert env.render().shape == (160, 320, 3)
    with pytest.raises(ValueError, match="render_mode"):
        make_gym_env("finger", render_mode="human")
