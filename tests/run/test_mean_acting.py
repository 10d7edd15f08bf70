"""train.mean_action_share: a share of the agent's training episodes acts with the deployed mean action."""
from __future__ import annotations

import sys

import pytest

from tracker_lite.config import ConfigError, make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.train_loop import MeanActing, train


def record_explore(monkeypatch, caller: str) -> list[bool]:
    """Agent.act's explore flag on every call made from a function named `caller` (not the evaluations')."""
    calls: list[bool] = []
    real = Agent.act

    def act(self, carry, obs, tau, explore=False):
        if sys._getframe(1).f_code.co_name == caller:
            calls.append(explore)
        return real(self, carry, obs, tau, explore=explore)

    monkeypatch.setattr(Agent, "act", act)
    return calls


def test_share_zero_never_draws_and_one_always_acts_with_the_mean():
    none, every = MeanActing(0.0, seed=3), MeanActing(1.0, seed=3)
    state = none.rng.bit_generator.state
    assert not any(none.next_episode() for _ in range(50))
    assert none.rng.bit_generator.state == state          # no draw: runs without the knob keep their streams
    assert all(every.next_episode() for _ in range(50))
    half = MeanActing(0.5, seed=4)
    assert 0.4 < sum(half.next_episode() for _ in range(400)) / 400 < 0.6


def test_the_share_is_checked():
    with pytest.raises(ConfigError, match="train.mean_action_share"):
        make_config("tiny", {"train.mean_action_share": 1.5})


@pytest.mark.parametrize("share", [0.0, 0.5, 1.0])
def test_train_acts_with_the_mean_in_that_share_of_episodes(tmp_path, monkeypatch, share):
    """Per episode after prefill, every agent step samples (explore) or every one takes the mean."""
    calls = record_explore(monkeypatch, "train")                  # the synchronous loop's acting
    cfg = make_config("tiny", {"train.steps": 1000, "train.mean_action_share": share})
    train(cfg, tmp_path / "run", log=lambda s: None, eval_limit_steps=5)
    steps = cfg.env.episode_steps
    assert len(calls) == cfg.train.steps - cfg.train.prefill_steps
    episodes = [calls[i:i + steps] for i in range(0, len(calls), steps)]
    assert all(len(set(ep)) == 1 for ep in episodes)                # one behaviour per episode
    means = sum(not ep[0] for ep in episodes)
    if share == 0.0:
        assert means == 0
    elif share == 1.0:
        assert means == len(episodes)
    else:
        assert 0 < means < len(episodes)


@pytest.mark.parametrize("share", [0.0, 1.0])
def test_the_threaded_collector_acts_with_the_mean_too(tmp_path, monkeypatch, share):
    from tracker_lite.run.runtime import Runtime
    calls = record_explore(monkeypatch, "_episode")               # the collector thread's acting
    over = {"train.steps": 600, "train.snapshot_every_s": 0.1, "train.eval_every": 0, "train.prefill_steps": 200,
            "train.train_ratio": 0.1, "env.episode_steps": 100, "train.pretrain_updates": 5,
            "train.mean_action_share": share}
    Runtime(make_config("tiny", over), tmp_path, speed=50.0, eval_limit_steps=5, log=lambda m: None).run()
    assert calls and set(calls) == {share == 0.0}
