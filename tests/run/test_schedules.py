"""Schedules: Every, Ratio and the learning-rate decay."""
import numpy as np
import pytest

from tracker_lite.config import ConfigError, make_config
from tracker_lite.model.agent import Agent
from tracker_lite.nn.tree import flatten
from tracker_lite.run.schedules import Every, Ratio, lr_scale


def test_every_fires_once_per_multiple():
    e = Every(100, start=250)
    assert [s for s in range(250, 600, 10) if e(s)] == [300, 400, 500]
    assert not any(Every(0)(s) for s in range(10))


def test_ratio_counts_from_prefill_and_from_a_resume():
    fresh = Ratio(0.5, offset=1000)
    assert fresh.due(999, 0) == 0 and fresh.due(1000, 0) == 0 and fresh.due(1010, 0) == 5
    assert fresh.due(36000, 17500) == 0 and fresh.over_cap(36000, 17500) and not fresh.over_cap(36002, 17500)
    # resumed during prefill: the same schedule as a fresh run
    assert Ratio(0.5, 1000, start_steps=400, start_updates=0).due(1010, 0) == 5
    # resumed at 36,000 steps with 17,500 updates at the same ratio: the schedule goes on unchanged
    same = Ratio(0.5, 1000, start_steps=36000, start_updates=17500)
    assert [same.due(s, 17500) for s in (36000, 36001, 36002, 36010)] == [fresh.due(s, 17500) for s in (36000, 36001, 36002, 36010)]
    # a fine-tune at another ratio: no burst of updates "owed" for the base run's steps, then 1 per step
    faster = Ratio(1.0, 1000, start_steps=36000, start_updates=17500)
    assert faster.due(36000, 17500) == 0 and faster.due(36001, 17500) == 1
    assert faster.due(45000, 17500) == 9000 and faster.over_cap(45000, 26500)
    slower = Ratio(0.1, 1000, start_steps=36000, start_updates=17500)
    assert slower.due(36005, 17500) == 0 and slower.due(36010, 17500) == 1


def test_lr_scale_is_constant_by_default_and_linear_over_the_decay_span():
    tc = make_config("default").train
    assert all(lr_scale(tc, s) == 1.0 for s in (0, 1000, tc.steps, 10 * tc.steps))
    tc = make_config("default", {"train.steps": 45000, "train.lr_decay_steps": 9000,
                                 "train.lr_final_fraction": 0.1}).train
    assert lr_scale(tc, 0) == lr_scale(tc, 36000) == 1.0
    assert lr_scale(tc, 40500) == pytest.approx(0.55) and lr_scale(tc, 45000) == pytest.approx(0.1)
    assert lr_scale(tc, 90000) == pytest.approx(0.1)
    xs = [lr_scale(tc, s) for s in range(36000, 45001, 500)]
    assert all(a >= b for a, b in zip(xs, xs[1:]))
    with pytest.raises(ConfigError, match="lr_final_fraction"):
        make_config("default", {"train.lr_final_fraction": 1.5})


def test_agent_updates_scale_with_lr_scale():
    from tests.model.test_agent import fake_batch
    cfg = make_config("tiny")
    frozen = Agent(cfg, seed=0)
    frozen.lr_scale = 0.0
    before = {k: v.copy() for k, v in flatten(frozen.state_tree()).items()}
    frozen.train(fake_batch(np.random.default_rng(0), 4, cfg.train.seq_len))
    assert all(np.array_equal(v, flatten(frozen.state_tree())[k]) for k, v in before.items())
    moving = Agent(cfg, seed=0)
    moving.train(fake_batch(np.random.default_rng(0), 4, cfg.train.seq_len))
    assert any(not np.array_equal(v, flatten(moving.state_tree())[k]) for k, v in before.items())


def test_lr_decay_spans_the_last_steps_of_any_budget():
    tc = make_config("default", {"train.steps": 2000, "train.lr_decay_steps": 9000,
                                 "train.lr_final_fraction": 0.0}).train
    assert lr_scale(tc, 0) == 1.0 and lr_scale(tc, 1000) == pytest.approx(0.5) and lr_scale(tc, 2000) == 0.0
    tc = make_config("default", {"train.steps": 36000, "train.lr_decay_steps": 0,
                                 "train.lr_final_fraction": 0.0}).train
    assert lr_scale(tc, 36000) == 1.0                              # no span: constant
    with pytest.raises(ConfigError, match="lr_decay_steps"):
        make_config("default", {"train.lr_decay_steps": -1})


def test_a_config_from_before_lr_decay_steps_keeps_its_schedule():
    from tracker_lite.config import from_dict, to_dict
    d = to_dict(make_config("default", {"train.steps": 45000, "train.lr_final_fraction": 0.0}))
    del d["train"]["lr_decay_steps"]
    d["train"]["lr_decay_start"] = 36000                           # a fine-tune run's config.json with the start step
    tc = from_dict(d).train
    assert tc.lr_decay_steps == 9000 and lr_scale(tc, 36000) == 1.0 and lr_scale(tc, 40500) == pytest.approx(0.5)
