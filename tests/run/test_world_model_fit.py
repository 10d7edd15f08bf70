"""A small world model fitted on simulator data learns: loss falls and it beats holding the last angle."""
from __future__ import annotations

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.wm_check import hold_rollouts, model_rollouts, rmse_at, windows
from tracker_lite.run.collect import collect_episodes
from tracker_lite.run.replay import Replay


def test_small_world_model_reduces_loss_and_beats_hold_last(tmp_path):
    cfg = make_config("debug", {"model.deter": 32, "model.hidden": 32, "train.batch": 8, "train.seq_len": 32})
    train_eps = collect_episodes(cfg, 1500, seed=0)
    test_eps = collect_episodes(cfg, 400, seed=1)
    replay = Replay(tmp_path, seed=0)
    for ep in train_eps:
        replay.add(ep)
    agent = Agent(cfg, seed=0)
    losses = [agent.train_world_model(replay.sample(8, 32))[0]["wm/loss"] for _ in range(250)]
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:20])
    wins = windows(test_eps, warmup=5, horizon=1, stride=3)
    model = rmse_at(model_rollouts(agent, test_eps, wins, 5, 1), test_eps, wins, horizons=(1,))[1]
    hold = rmse_at(hold_rollouts(test_eps, wins, 1), test_eps, wins, horizons=(1,))[1]
    print(f"1-step angle RMSE: model {model:.2f} deg, hold-last {hold:.2f} deg")
    assert model < hold, (model, hold)
