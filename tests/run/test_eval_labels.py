"""The evaluation table names Tracker's column `tracker` (train's final table), a registry controller by its name."""
from __future__ import annotations

from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.evaluate import evaluate_policy, evaluate_suite, format_table


def test_trackers_column_is_called_tracker():
    cfg = make_config("tiny")
    table = format_table(evaluate_policy(cfg, Agent(cfg, seed=0), None, seed=0, limit_steps=3))
    assert "| MSE [deg^2] | tracker |" in table and "custom" not in table


def test_a_registry_controller_keeps_its_name():
    table = format_table(evaluate_suite(make_config("tiny"), "pid", "manip", limit_steps=3))
    assert "| MSE [deg^2] | pid |" in table
