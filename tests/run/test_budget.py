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


def test_pi_budget_scales_the_development_core_and_says_when_the_recipe_is_not_held():
    from tracker_lite.run.budget import PI_CORE_SPEED, pi_budget
    rows = pi_budget(0.05, _cfg(0.5, 0.0), machine="x86_64")         # 50 ms here: 2 updates per 100 ms step
    assert [r["core"] for r in rows] == ["this machine (x86_64)", "Pi 4 core (scaled x7)", "Pi 5 core (scaled x4)"]
    here, pi4, pi5 = rows
    assert here["updates_per_step"] == 2.0 and here["met"] and here["wall_factor"] == 1.0
    assert abs(pi4["update_ms"] - 350.0) < 1e-9 and abs(pi4["updates_per_step"] - 2 / 7) < 1e-12
    assert not pi4["met"] and abs(pi4["wall_factor"] - 0.5 / (2 / 7)) < 1e-12     # 1.75x the real time
    assert abs(pi5["updates_per_step"] - 0.5) < 1e-12 and pi5["met"]               # exactly the recipe's 0.5
    assert set(PI_CORE_SPEED) == {"Pi 4", "Pi 5"}
    assert [r["core"] for r in pi_budget(0.05, _cfg(0.5, 0.0), machine="aarch64")] == ["this machine (aarch64)"]
