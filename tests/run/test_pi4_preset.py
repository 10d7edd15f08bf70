"""The pi4 preset: the residual controller imagining 10 steps from 32 start states, on any plant preset."""
from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import ConfigError, make_config
from tracker_lite.control import build_pid
from tracker_lite.control.pid import PIDLaw
from tracker_lite.model import agent as agent_mod
from tracker_lite.model.agent import Agent
from tracker_lite.run.budget import synthetic_batch
from tracker_lite.run.driver import training_trajectories


def test_pi4_is_the_residual_at_10_steps_from_32_starts_and_joins_a_plant_preset():
    cfg = make_config("pi4")
    assert (cfg.ac.controller, cfg.ac.residual_horizon, cfg.ac.start_states) == ("tracker+pid", 10, 32)
    assert cfg.ac.imagined_steps == 10 and cfg.train.train_ratio == make_config().train.train_ratio
    finger = make_config("finger+pi4")
    assert finger.ac.imagined_steps == 10 and finger.ac.start_states == 32 and finger.ac.controller == "tracker+pid"
    assert finger.env == make_config("finger").env and finger.train == make_config("finger").train
    assert finger.ac.actor_ema == make_config("finger").ac.actor_ema


def test_pi4_with_a_window_too_short_for_its_horizon_is_refused_naming_the_key():
    with pytest.raises(ConfigError, match=r"ac.residual_horizon.*\[1, 9\]"):
        make_config("pi4", {"train.seq_len": "20"})           # 10 imagined steps after a 10-step warm-up need 21


def test_a_pi4_update_imagines_10_steps_from_32_start_states(monkeypatch):
    cfg = make_config("pi4")
    pid = PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0, pid=pid)
    seen = []
    real = agent_mod.AC.imagine_forward

    def spy(wm, d, actor, critic, cfg_, h, z, taus, noise, *rest):
        seen.append((h.shape[0], taus.shape[1], noise.shape[1]))
        return real(wm, d, actor, critic, cfg_, h, z, taus, noise, *rest)

    monkeypatch.setattr(agent_mod.AC, "imagine_forward", spy)
    metrics = agent.train(synthetic_batch(cfg, agent.d))
    assert seen == [(32, 11, 10)]                              # start states, targets s_0..s_H, actions
    assert agent.updates == 1 and all(v == v for v in metrics.values())


def test_bench_times_the_pi4_recipe_and_prints_its_budget():
    res = CliRunner().invoke(main, ["bench", "--preset", "pi4", "--updates", "1", "--json"])
    assert res.exit_code == 0, res.output
    d = json.loads(res.stdout)
    sizes = d["model"]["sizes"]
    assert (sizes["controller"], sizes["horizon"], sizes["start_states"]) == ("tracker+pid", 10, 32)
    assert d["model"]["ac_update_ms"] > 0 and d["pi_budget"][0]["train_ratio"] == 0.5
