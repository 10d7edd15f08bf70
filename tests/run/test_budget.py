"""The start-up budget: measuring an update leaves the agent as it was; the warning says what the floor will do."""
import dataclasses

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.nn.tree import flatten
from tracker_lite.run.budget import measure_update_s, ratio_note, synthetic_batch
from tracker_lite.run.driver import training_trajectories


def test_measuring_trains_a_copy_and_leaves_the_agent_untouched():
    cfg = make_config("tiny")
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0)
    before = {k: v.copy() for k, v in flatten(agent.state_tree()).items()}
    draw = np.random.default_rng(0).bit_generator.state
    agent.rng = np.random.default_rng(0)
    s = measure_update_s(agent, updates=1)
    assert s > 0
    assert agent.updates == 0 and agent.rng.bit_generator.state == draw
    for k, v in flatten(agent.state_tree()).items():
        np.testing.assert_array_equal(v, before[k], err_msg=k)
    b = synthetic_batch(cfg, agent.d)
    assert b["obs"].shape == (cfg.train.batch, cfg.train.seq_len, agent.d.obs) and b["obs"].dtype == np.float32


def _cfg(ratio, floor):
    cfg = make_config("default")
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, train_ratio=ratio, ratio_floor=floor))


def test_the_note_says_what_the_floor_will_do():
    period = make_config("default").env.control_period_s            # 0.1 s: 10 steps/s
    assert ratio_note(0.05, _cfg(0.5, 0.0)) is None                   # 20 updates/s >= 5 asked for
    note = ratio_note(0.4, _cfg(0.5, 0.0))                            # 2.5 updates/s: 0.25 per step
    assert "0.25 updates per step" in note and "train.train_ratio 0.5" in note and "never waits" in note
    assert "will not wait" in ratio_note(0.4, _cfg(0.5, 0.2))         # 0.25 per step is above the floor
    held = ratio_note(0.4, _cfg(0.5, 0.4))                            # below the floor: the collector holds
    assert "holds (vented)" in held and "62 % of real time" in held
    assert ratio_note(0.4, _cfg(0.5, 0.0), speed=0.1) is None         # a slowed simulator asks for less
    assert period == 0.1
