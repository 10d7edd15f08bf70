"""The optional gymnasium adapter: imports without gymnasium; checked by gymnasium when present."""
from __future__ import annotations

import importlib

import pytest


def test_module_imports_without_gymnasium():
    mod = importlib.import_module("tracker_lite.envs.gym_adapter")
    assert hasattr(mod, "make_gym_env")


def test_gymnasium_env_checker():
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from tracker_lite.config import EnvConfig
    from tracker_lite.envs.gym_adapter import make_gym_env
    env = make_gym_env(EnvConfig(preset="finger"), seed=0)
    assert isinstance(env, gymnasium.Env)
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=5)
    assert env.observation_space.contains(obs)
