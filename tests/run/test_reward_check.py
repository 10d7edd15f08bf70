"""The reward check of `eval --world-model`: the head's optimum angle error and the tracking offset."""
from __future__ import annotations

import benchmark_scripts
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.wm_check import format_report, head_optimum, reward_report
from tracker_lite.run.collect import collect_episodes


@pytest.mark.parametrize("shift", [[-0.4], [0.7], [0.3, -1.2]])
def test_head_optimum_recovers_a_shifted_tracking_term(shift):
    rng = np.random.default_rng(0)
    alpha, n = 40.0, len(shift)
    e = rng.normal(0.0, 1.5, size=(4000, n))                                  # (N, n) angle errors, deg
    other = rng.normal(0.0, 1e-3, size=4000)                                  # terms that do not depend on e
    r = -np.sum((e / alpha) ** 2, axis=1) + other
    r_hat = -np.sum(((e - np.array(shift)) / alpha) ** 2, axis=1) + other + rng.normal(0.0, 1e-5, size=4000)
    np.testing.assert_allclose(head_optimum(e, r_hat, r, alpha), shift, atol=0.02)


def test_head_optimum_of_an_exact_head_is_zero_and_bad_shapes_are_refused():
    e = np.linspace(-3, 3, 50)
    r = -(e / 40.0) ** 2
    np.testing.assert_allclose(head_optimum(e, r, r, 40.0), [0.0], atol=1e-12)
    with pytest.raises(ValueError, match="matching rows"):
        head_optimum(e, r[:-1], r, 40.0)


def test_reward_report_measures_the_offset_of_the_episodes_it_is_given():
    cfg = make_config("tiny")
    agent = Agent(cfg, seed=0)
    eps = collect_episodes(cfg, 300, seed=0)
    rep = reward_report(agent, eps, skip=10)
    T = min(len(ep["obs"]) for ep in eps)
    offset = np.mean([ep["obs"][10:T, 0] - ep["target"][10:T, 0] for ep in eps])
    assert rep["steps"] == len(eps) * (T - 10)
    assert rep["tracking_bias_deg"][0] == pytest.approx(offset, abs=1e-6)
    assert all(np.isfinite(rep[k]).all() for k in ("head_optimum_deg", "angle_code_bias_deg", "angle_code_rmse_deg"))
    assert rep["angle_code_rmse_deg"][0] >= abs(rep["angle_code_bias_deg"][0])
    text = format_report({"model": {1: 1.0}, "hold": {1: 2.0}, "arx": {1: 3.0}, "windows": 4, "reward": rep})
    assert "reward head's optimum angle error" in text and f"{rep['tracking_bias_deg'][0]:+.2f}" in text
    with pytest.raises(ValueError, match="too short"):
        reward_report(agent, eps, skip=T)


def test_action_response_branches_share_the_plants_noise_and_have_the_muscles_signs():
    """Both branches start from deep copies of the env: a vanishing perturbation changes the simulated angle
    by (almost) nothing, sensor noise included; a real one moves it the way each muscle pulls."""
    action_response = benchmark_scripts.load("model_check").action_response
    cfg = make_config("finger+tiny")
    agent = Agent(cfg, seed=0)
    tiny = action_response(agent, cfg, episodes=1, hold=2, delta=1e-4, every=20)
    assert tiny["points"] >= 3 and len(tiny["muscles"]) == 2
    for mu in tiny["muscles"]:
        assert np.abs(mu["sim"]).max() < 0.05                        # sensor noise alone would be ~0.1-0.5 deg
        assert np.all(np.isfinite(mu["model"])) and np.isfinite(mu["slope"])
    big = action_response(agent, cfg, episodes=1, hold=3, delta=0.5, every=20)
    flexor, extensor = big["muscles"]
    assert flexor["sim"].mean() > 0.5 and extensor["sim"].mean() < -0.5
    with pytest.raises(ValueError, match="delta"):
        action_response(agent, cfg, delta=0.0)
