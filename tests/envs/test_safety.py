"""SafetyWrapper around any env: clamps, ROM gate, VENT + message + latch on every trigger, data kept."""
from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from tracker_lite.envs.safety import SafeStateError, SafetyWrapper, safe_range, sigterm_as_interrupt


class FakeEnv:
    """A 1-joint, 2-muscle env that records what reached it."""

    n_joints, n_muscles, period_s, p_limit_kpa, angle_range_deg = 1, 2, 0.1, 300.0, (-25.0, 40.0)

    def __init__(self):
        self.angle, self.actions, self.vents, self.closed = 0.0, [], 0, False
        self.fail_with: BaseException | None = None
        self.next_obs: np.ndarray | None = None

    def reset(self, seed=None, options=None):
        return np.array([self.angle, 0.0, 0.0, 0.0]), {}

    def step(self, a):
        if self.fail_with is not None:
            raise self.fail_with
        self.actions.append(np.array(a))
        obs = self.next_obs if self.next_obs is not None else np.array([self.angle, 0.0, a[0], a[1]])
        return obs, 0.0, False, False, {"t_s": 0.1 * len(self.actions)}

    def vent(self):
        self.vents += 1

    def close(self):
        self.closed = True


@pytest.fixture
def fake():
    env = FakeEnv()
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    return env, safe


def test_every_command_is_clamped_to_the_limit(fake):
    env, safe = fake
    safe.step([1e9, -5.0])
    safe.step([299.0, 300.5])
    assert np.array_equal(env.actions[0], [300.0, 0.0]) and np.array_equal(env.actions[1], [299.0, 300.0])
    assert safe.counters["clamped"] == 2


def test_a_lower_user_limit_than_the_env_wins():
    env = FakeEnv()
    safe = SafetyWrapper(env, p_limit_kpa=120.0, log=lambda m: None)
    safe.reset()
    safe.step([250.0, 250.0])
    assert np.array_equal(env.actions[0], [120.0, 120.0])


@pytest.mark.parametrize("bad", [[np.nan, 1.0], [np.inf, 0.0], [0.0, -np.inf]])
def test_non_finite_action_vents_latches_and_keeps_the_episode(fake, bad):
    env, safe = fake
    episode = [safe.step([10.0, 0.0])]
    episode.append(safe.step(bad))
    obs, reward, terminated, truncated, info = episode[-1]
    assert truncated and not terminated and info["safe_state"] == "non_finite_action"
    assert "non-finite" in info["safe_state_message"] and env.vents == 1
    assert len(env.actions) == 1                       # the bad action never reached the env
    assert np.array_equal(obs, episode[0][0])          # last valid observation
    with pytest.raises(SafeStateError, match="acknowledge"):
        safe.step([1.0, 1.0])
    with pytest.raises(SafeStateError):
        safe.reset()
    safe.acknowledge()
    safe.reset()
    safe.step([1.0, 1.0])
    assert len(env.actions) == 2


def test_wrong_shape_action_is_a_trigger(fake):
    env, safe = fake
    *_, truncated, info = safe.step([1.0, 2.0, 3.0])
    assert truncated and info["safe_state"] == "bad_action" and env.vents == 1


def test_exception_inside_step_is_a_trigger(fake):
    env, safe = fake
    env.fail_with = OSError("I/O error on the sensor bus")
    *_, truncated, info = safe.step([1.0, 1.0])
    assert truncated and info["safe_state"] == "exception" and "sensor bus" in info["safe_state_message"]
    assert env.vents == 1


def test_safe_state_error_from_the_inner_env_keeps_its_reason(fake):
    env, safe = fake
    env.fail_with = SafeStateError("telemetry_stopped", "no valid TELEM for 300 ms")
    *_, truncated, info = safe.step([1.0, 1.0])
    assert info["safe_state"] == "telemetry_stopped" and safe.events == [("telemetry_stopped",
                                                                          "no valid TELEM for 300 ms")]


def test_non_finite_observation_is_a_trigger(fake):
    env, safe = fake
    env.next_obs = np.array([np.nan, 0.0, 0.0, 0.0])
    *_, truncated, info = safe.step([1.0, 1.0])
    assert truncated and info["safe_state"] == "non_finite_observation" and env.vents == 1


def test_angle_outside_the_hard_range_is_a_trigger(fake):
    env, safe = fake
    assert safe_range(env) == (-35.0, 50.0)
    env.next_obs = np.array([50.5, 0.0, 0.0, 0.0])
    obs, _, _, truncated, info = safe.step([1.0, 1.0])
    assert truncated and info["safe_state"] == "angle_out_of_range" and "50.5" in info["safe_state_message"]
    assert env.vents == 1


def test_rom_gate_does_not_push_further_past_an_edge(fake):
    env, safe = fake
    safe.step([100.0, 50.0])                               # last command
    env.next_obs = np.array([49.0, 5.0, 100.0, 50.0])      # 1 deg from the upper edge, moving up
    safe.step([100.0, 50.0])
    safe.step([250.0, 0.0])                                 # wants more flexion, less extension
    assert np.array_equal(env.actions[-1], [100.0, 50.0])
    assert safe.counters["rom_gated"] >= 1
    safe.step([20.0, 200.0])                                # moving away from the edge is allowed
    assert np.array_equal(env.actions[-1], [20.0, 200.0])


def test_ctrl_c_in_the_loop_vents_and_the_data_is_kept():
    env = FakeEnv()
    kept = []
    with pytest.raises(KeyboardInterrupt):
        with SafetyWrapper(env, log=lambda m: None) as safe:
            safe.reset()
            for k in range(10):
                if k == 3:
                    raise KeyboardInterrupt
                kept.append(safe.step([10.0, 0.0]))
    assert len(kept) == 3 and env.vents >= 1 and env.closed
    assert safe.events[0][0] == "interrupted"


def test_exception_in_the_caller_vents_and_propagates():
    env = FakeEnv()
    with pytest.raises(ZeroDivisionError):
        with SafetyWrapper(env, log=lambda m: None) as safe:
            safe.reset()
            1 / 0
    assert env.vents >= 1 and safe.events[0][0] == "exception" and "ZeroDivisionError" in safe.events[0][1]


def test_sigterm_becomes_an_interrupt_that_vents():
    old = signal.getsignal(signal.SIGTERM)
    env = FakeEnv()
    try:
        sigterm_as_interrupt()
        with pytest.raises(KeyboardInterrupt):
            with SafetyWrapper(env, log=lambda m: None) as safe:
                safe.reset()
                os.kill(os.getpid(), signal.SIGTERM)
                for _ in range(1000):                      # the handler runs between bytecodes
                    safe.step([1.0, 1.0])
    finally:
        signal.signal(signal.SIGTERM, old)
    assert env.vents >= 1 and env.closed


def test_messages_are_printed_for_the_operator(capsys):
    env = FakeEnv()
    safe = SafetyWrapper(env)
    safe.reset()
    safe.step([np.nan, 0.0])
    err = capsys.readouterr().err
    assert "SAFE STATE (non_finite_action)" in err and "vented" in err and "operator" in err


def test_around_the_simulator():
    from tracker_lite.config import make_config
    from tracker_lite.envs import make_env
    cfg = make_config()
    sim = make_env(cfg.env, 0)
    safe = SafetyWrapper(sim, log=lambda m: None)
    obs, _ = safe.reset(seed=0)
    for _ in range(5):
        obs, _, _, truncated, info = safe.step([1e6, -1.0])
        assert not truncated and np.array_equal(info["action_applied_kpa"], [300.0, 0.0])
    t = info["t_s"]
    *_, truncated, info = safe.step([np.nan, 0.0])
    assert truncated and info["safe_state"] == "non_finite_action"
    assert sim.sim.t == pytest.approx(t)                   # the NaN step did not advance the simulator
    assert safe.safe_range_deg == (-35.0, 50.0)
