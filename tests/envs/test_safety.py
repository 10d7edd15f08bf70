"""SafetyWrapper around any env: clamps, ROM gate, VENT + message + latch on every trigger, data kept."""
from __future__ import annotations

import dataclasses
import os
import signal

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.envs.plausibility import GENERIC, Response
from tracker_lite.envs.range_gate import GateParams
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper, safe_range, sigterm_as_interrupt
from tracker_lite.users.calibrate import Procedure, run_procedure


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


# for tests of the clamp and the rate limit: the range gate (tests/envs/test_range_gate.py) wide open
WIDE_OPEN = GateParams(margin_deg=0.0, lag_s=0.0, decel_dps2=1e12, ramp_deg=1e-9, kpa_per_deg=1e9)


def test_every_command_is_clamped_to_the_limit(fake):
    env, safe = fake
    safe.gate = WIDE_OPEN
    safe.step([1e9, -5.0])
    safe.step([1e9, -5.0])
    safe.step([299.0, 300.5])
    safe.step([299.0, 300.5])
    assert np.array_equal(env.actions[1], [300.0, 0.0]) and np.array_equal(env.actions[3], [299.0, 300.0])
    assert safe.counters["clamped"] == 4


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


def test_rom_gate_brakes_at_an_edge(fake):
    env, safe = fake
    safe.step([100.0, 50.0])                               # last command
    for angle in (10.0, 20.0, 30.0, 40.0, 49.0):           # up to 1 deg from the upper edge, moving up (no step
        env.next_obs = np.array([angle, 5.0, 100.0, 50.0])  # is a jump no finger makes)
        safe.step([100.0, 50.0])
    safe.step([250.0, 0.0])                                 # wants more flexion, less extension
    assert env.actions[-1][0] == 0.0 and env.actions[-1][1] >= 50.0   # flexor vented, the extensor may not fall
    assert safe.counters["rom_gated"] >= 1
    env.next_obs = np.array([30.0, -5.0, 20.0, 150.0])     # well inside, moving away from the edge
    safe.step([20.0, 150.0])
    safe.step([20.0, 200.0])                                # more drive away from the edge is allowed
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
    safe.gate = WIDE_OPEN
    obs, _ = safe.reset(seed=0)
    for k in range(5):
        obs, _, _, truncated, info = safe.step([1e6, -1.0])
        applied = info["action_applied_kpa"]                 # rate limit first, then the ROM gate holds it
        assert not truncated and applied[1] == 0.0 and (applied[0] == 200.0 if k == 0 else 200.0 <= applied[0] <= 300.0)
    t = info["t_s"]
    *_, truncated, info = safe.step([np.nan, 0.0])
    assert truncated and info["safe_state"] == "non_finite_action"
    assert sim.sim.t == pytest.approx(t)                   # the NaN step did not advance the simulator
    assert safe.safe_range_deg == (-35.0, 50.0)


def test_rate_limit_per_muscle_both_ways(fake):
    env, safe = fake
    safe.gate = WIDE_OPEN
    step = safe.max_step_kpa                                 # (m,) default 2000 kPa/s x 0.1 s
    assert np.array_equal(step, [200.0, 200.0])
    for a in ([300.0, 300.0], [300.0, 300.0], [0.0, 300.0], [0.0, 0.0]):
        safe.step(a)
    assert [list(a) for a in env.actions] == [[200, 200], [300, 300], [100, 300], [0, 100]]
    assert safe.counters["rate_limited"] == 3


def test_a_per_user_rate_limit_and_one_from_the_env():
    env = FakeEnv()
    safe = SafetyWrapper(env, rate_limit_kpa_s=[500.0, 1000.0], log=lambda m: None)
    safe.reset()
    safe.step([300.0, 300.0])
    assert np.array_equal(env.actions[0], [50.0, 100.0])
    env.rate_limit_kpa_s = 300.0                             # a RigEnv carries the user's value
    assert np.array_equal(SafetyWrapper(env, log=lambda m: None).max_step_kpa, [30.0, 30.0])
    with pytest.raises(ValueError, match="rate_limit_kpa_s"):
        SafetyWrapper(env, rate_limit_kpa_s=np.nan)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=False, allow_infinity=True), st.floats(allow_nan=False, allow_infinity=True)),
                min_size=1, max_size=30), st.floats(min_value=1.0, max_value=5000.0))
def test_property_consecutive_commands_never_differ_by_more_than_the_limit(actions, rate):
    env = FakeEnv()
    safe = SafetyWrapper(env, rate_limit_kpa_s=rate, log=lambda m: None)
    safe.reset()
    for a in actions:
        if safe.step(a)[3]:                                  # an infinite action: safe state, episode over
            break
    sent = np.array([[0.0, 0.0]] + [list(a) for a in env.actions])        # (T+1, m), 0 after reset
    assert np.all(np.abs(np.diff(sent, axis=0)) <= rate * 0.1 + 1e-9)
    assert np.all((sent >= 0) & (sent <= 300.0))


def _feed(safe, env, obs_list, t_list=None):
    for k, o in enumerate(obs_list):
        env.next_obs, env.next_t = np.array(o, dtype=np.float64), (None if t_list is None else t_list[k])
        out = safe.step([0.0, 0.0])
        if out[3]:
            return out
    return out


class TimedEnv(FakeEnv):
    next_t = None

    def step(self, a):
        obs, r, term, trunc, info = super().step(a)
        if self.next_t is not None:
            info = {**info, "t_s": self.next_t}
        return obs, r, term, trunc, info


@pytest.fixture
def timed():
    env = TimedEnv()
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    return env, safe


# the joint of these tests: 0.2 deg/kPa above 40 kPa, 6 deg of hysteresis, resting at 13.4 deg
JOINT = Response(gain_deg_per_kpa=0.2, dead_kpa=40.0, hysteresis_deg=6.0, rest_deg=13.4)


@pytest.fixture
def calibrated():
    env = TimedEnv()
    env.response, env.angle = JOINT, JOINT.rest_deg
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    return env, safe


def _frozen_at(safe, env, readings, pressures):
    """The step (1-based) at which the wrapper called the reading frozen, or None; readings and (pf, pe) per step."""
    for k, (a, (pf, pe)) in enumerate(zip(readings, pressures), start=1):
        env.next_obs = np.array([a, 0.0, pf, pe])
        *_, truncated, info = safe.step([pf, pe])
        if truncated:
            assert info["safe_state"] == "sensor_frozen", info
            return k
    return None


@pytest.mark.parametrize("noise", [0.0, 0.03, 0.05])
def test_a_reading_that_stops_following_the_commands_is_caught_within_1_s(calibrated, noise):
    """The pressures wind up as a PID's against a stuck reading: +5 kPa a period from the rest, so the joint
    should be moving from the first period past its dead zone; the stuck reading (exact or noisy) is caught
    within 10 periods (1 s at 100 ms) of that."""
    env, safe = calibrated
    rng = np.random.default_rng(3)
    steps = 40
    pf = [40.0 + 5.0 * k for k in range(1, steps + 1)]          # past the 40 kPa dead zone from step 1
    readings = 13.4 + noise * rng.standard_normal(steps)
    at = _frozen_at(safe, env, readings, [(p, 0.0) for p in pf])
    assert at is not None and at <= 10, at
    assert "frozen at" in safe.events[0][1] and env.vents == 1
    with pytest.raises(SafeStateError):
        safe.step([0.0, 0.0])


def test_a_stuck_reading_is_caught_whatever_it_reads(calibrated):
    """Stuck far from where the pressures hold the joint, at the same pressures swinging the other way."""
    env, safe = calibrated
    env.angle = 33.0
    safe.reset()
    pe = [60.0 + 10.0 * k for k in range(20)]                   # extensor drive: the joint should go down
    at = _frozen_at(safe, env, [33.0] * 20, [(0.0, p) for p in pe])
    assert at is not None and at <= 10, at


def test_a_following_or_a_quiet_or_a_hysteretic_joint_is_not_frozen(calibrated):
    env, safe = calibrated
    rng = np.random.default_rng(4)
    pf = [40.0 + 5.0 * k for k in range(30)]
    follows = [JOINT.angle(p, 0.0) - 1.0 + 0.05 * rng.standard_normal() for p in pf]   # lagging a degree
    assert _frozen_at(safe, env, follows, [(p, 0.0) for p in pf]) is None
    quiet = [13.4 + 0.02 * rng.standard_normal() for _ in range(30)]
    assert _frozen_at(safe, env, quiet, [(40.0, 0.0)] * 30) is None          # held pressure, the joint still
    # a reversal inside the hysteresis (6 deg: 30 kPa at 0.2 deg/kPa) moves nothing: not a frozen reading
    wiggle = [60.0 + 12.0 * np.sin(k / 3.0) for k in range(30)]
    assert _frozen_at(safe, env, [JOINT.angle(60.0, 0.0)] * 30, [(p, 0.0) for p in wiggle]) is None
    assert not safe.events


def test_an_impossible_jump_inside_the_range_is_a_safe_state(calibrated):
    env, safe = calibrated
    *_, truncated, info = _feed(safe, env, [[10.0, 0, 0, 0], [10.5, 0, 0, 0], [31.0, 0, 0, 0]])   # steady pressure
    assert truncated and info["safe_state"] == "sensor_jump" and "jumped 20.5 deg" in info["safe_state_message"]
    assert "the 11.0 deg the calibrated response allows" in info["safe_state_message"]      # 6 + 5 at rest


def test_a_fast_move_the_pressures_explain_is_not_a_jump(calibrated):
    env, safe = calibrated
    # flexor 40 -> 140 kPa in one period: the response moves 20 deg, so a 20 deg step is believable
    assert not _feed(safe, env, [[13.4, 0, 40, 0], [13.4, 0, 40, 0], [33.4, 0, 140, 0]])[3]


def test_a_stick_slip_with_the_pressures_is_not_a_jump_but_one_against_them_is(calibrated):
    """A sticking joint held at 36.6 deg vented, then an extensor step to 133 kPa: it slips 31.4 deg down in one
    period (rfric20 in calibration). The response's own span allows 6 + 5 + 18.6 deg; the pressures pushed down,
    so it is believed. The same jump up, against the extensor, is no finger's."""
    env, safe = calibrated
    env.angle = 36.6
    safe.reset()
    vented = [[36.6, 0, 0, 0]] * 3
    assert not _feed(safe, env, vented + [[36.6, 0, 0, 133.0], [5.2, 0, 0, 133.0]])[3]
    assert not safe.events
    env.angle = 5.2
    safe.reset()
    *_, truncated, info = _feed(safe, env, [[5.2, 0, 0, 0]] * 3 + [[5.2, 0, 0, 133.0], [36.6, 0, 0, 133.0]])
    assert truncated and info["safe_state"] == "sensor_jump" and "jumped 31.4 deg" in info["safe_state_message"]
    assert "not the way they pushed it" in info["safe_state_message"]


def test_a_jump_after_the_reading_followed_the_pressures_is_a_jump(calibrated):
    """Flexor 40 -> 110 kPa: the joint follows the 14 deg the response says within two periods; 0.4 s later, the
    pressure steady, a further 20.5 deg up is owed to nothing (the connector, not a slip)."""
    env, safe = calibrated
    followed = [[13.4, 0, 40, 0], [20.4, 0, 110, 0], [27.4, 0, 110, 0]] + [[27.4, 0, 110, 0]] * 4
    assert not _feed(safe, env, followed)[3]
    *_, truncated, info = _feed(safe, env, [[47.9, 0, 110, 0]])
    assert truncated and info["safe_state"] == "sensor_jump" and "jumped 20.5 deg" in info["safe_state_message"]


def test_a_slip_wider_than_the_range_is_a_jump(calibrated):
    env, safe = calibrated
    safe.sensor.response = dataclasses.replace(safe.sensor.response, lo_deg=0.0, hi_deg=30.0)   # 30 deg reachable
    env.angle = 36.6
    safe.reset()
    *_, truncated, info = _feed(safe, env, [[36.6, 0, 0, 0]] * 3 + [[36.6, 0, 0, 300.0], [3.6, 0, 0, 300.0]])
    assert truncated and info["safe_state"] == "sensor_jump" and "jumped 33.0 deg" in info["safe_state_message"]


def test_calibrating_a_sticking_finger_over_a_rig_is_not_stopped_by_its_slips():
    """rfric20 behind the supervisor's generic response (a rig before any calibration, as over the emulator): its
    extensor pulses make 30-32 deg stick-slip jumps in one period; the calibration runs to its end."""
    cfg = make_config("finger", {"env.participant": "rfric20", "env.p_limit_kpa": 300.0})
    env = make_env(cfg.env, 0)
    env.response = GENERIC
    safe = SafetyWrapper(env, angle_range_deg=(-49.0, 109.0), log=lambda m: None)
    trace: list = []
    run_procedure(safe, Procedure(300.0, (-30.0, 90.0), None), trace=trace)
    steps = np.abs(np.diff(np.array(trace)[:, 3]))
    assert not safe.events and steps.max() > 30.0, (safe.events, steps.max())


def test_beyond_the_range_is_reported_as_out_of_range_not_as_a_jump(timed):
    env, safe = timed
    *_, truncated, info = _feed(safe, env, [[10.0, 0, 0, 0], [10.5, 0, 0, 0], [-85.0, 0, 0, 0]])
    assert truncated and info["safe_state"] == "angle_out_of_range"


def test_a_reading_that_stops_updating_is_a_safe_state(timed):
    env, safe = timed
    *_, truncated, info = _feed(safe, env, [[10.0, 0, 0, 0]] * 3, [0.1, 0.2, 0.2])
    assert truncated and info["safe_state"] == "sensor_stale" and "stopped updating" in info["safe_state_message"]
