"""Properties: whatever the policy outputs, no pressure above the user's limit is ever written on the
wire, and no CMD of one ARM moves a set-point by more than the slew limit from what the device holds
when it arrives (the previous CMD's until its ttl runs out, then 0) (rows F1, F2)."""
from __future__ import annotations

import time

import numpy as np
from hypothesis import HealthCheck, example, given, settings, strategies as st

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
from devices import DEVICES  # noqa: F401 - conftest runs the device tests on both devices
from tracker_lite.hw.rig_env import open_rig_env
from hypothesis_profiles import examples

LIMIT_KPA = 200.0
LIMIT_RAW = 2000
RATE_KPA_S = 500.0          # 50 kPa per period: the limit binds within these short episodes
SLEW_RAW = 500
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 200.0, 200.04, 200.1, 1e-320, -0.0]),
                 st.floats(min_value=-10.0, max_value=400.0))
actions = st.lists(st.tuples(wild, wild), min_size=1, max_size=8)


def _wire_cmds(link) -> list[tuple[int, ...]]:
    return [m.pressure for _, _, m in link.sent if isinstance(m, P.Cmd)]


def _steps_per_arm(msgs, period_ms: int = 100, ttl_ms: int = 250) -> list[int]:
    """Per CMD, the largest change of any set-point from what the device may hold when it arrives,
    restarting at each ARM: the previous CMD's set-points until that CMD's ttl ran out (its ref_t_ms
    + ttl_ms), 0 after (docs/protocol.md 4.1); either when the CMD answers a TELEM less than a period
    before the end of that hold."""
    steps, prev, until = [], None, None
    for m in msgs:
        if isinstance(m, P.Arm):
            prev, until = (0, 0), None
        elif isinstance(m, P.Cmd) and prev is not None:
            if until is None or P.age_ms(m.ref_t_ms, until) >= 0:
                bases = [(0, 0)]
            elif P.age_ms(until, m.ref_t_ms) >= period_ms:
                bases = [prev]
            else:
                bases = [prev, (0, 0)]
            steps.append(max(abs(a - b) for base in bases for a, b in zip(m.pressure, base)))
            prev, until = m.pressure, (m.ref_t_ms + ttl_ms) & P.U32_MAX
    return steps


def test_no_pressure_above_the_limit_on_the_wire(emulators):
    emu = emulators()
    cfg = make_config("default", {"env.p_limit_kpa": LIMIT_KPA, "env.rate_limit_kpa_s": RATE_KPA_S})
    env = open_rig_env(emu.path, cfg, log=lambda m: None)
    env.settle_s = 0.1
    safe = SafetyWrapper(env, log=lambda m: None)
    try:
        @settings(max_examples=examples(40), deadline=None, suppress_health_check=list(HealthCheck))
        @given(actions)
        @example([(400.0, 400.0)] * 8)                       # reaches the limit through the slew limit (4 periods
                                                             # of 500 raw; 8 so that a late CMD on a busy host,
                                                             # which the slew limit then holds back, still gets there)
        def episode(acts):
            if safe.latched is not None:
                safe.acknowledge()
            try:
                safe.reset()
            except SafeStateError:
                return
            for a in acts:
                *_, truncated, _ = safe.step(np.array(a))
                if truncated:
                    break

        episode()
        sent, received = _wire_cmds(env.link), emu.cmd_pressures()
        assert sent and received                             # the property was exercised
        assert max(max(p) for p in sent) <= LIMIT_RAW
        assert max(max(p) for p in received) <= LIMIT_RAW
        assert max(max(p) for p in sent) == LIMIT_RAW        # ... and the limit itself was reached
        assert env.slew_raw == SLEW_RAW
        host_steps = _steps_per_arm(m for _, _, m in env.link.sent)
        device_steps = _steps_per_arm(m for _, _, m in emu.received)
        assert host_steps and max(host_steps) == SLEW_RAW       # reached, never exceeded, by the host
        assert max(device_steps) <= SLEW_RAW                     # ... and so on what the device received
        assert emu.snapshot()["slew_limited"] == 0              # the firmware never had to cut one
    finally:
        safe.close()


@settings(max_examples=examples(300), deadline=None)
@given(st.tuples(wild, wild))
def test_rig_conversion_never_exceeds_the_limit(a):
    raw = [P.pressure_cmd_to_wire(float(x), LIMIT_RAW) for x in a]
    assert all(0 <= r <= LIMIT_RAW for r in raw)
    for x, r in zip(a, raw):
        if not np.isfinite(x) or x <= 0:
            assert r == 0                                    # non-finite or negative -> vented muscle


def test_slew_window_follows_what_the_device_holds(rig):
    """After ARM, or once the last CMD's ttl has run out, the base is 0; a period or more before the hold
    ends, the last set-point; closer than that, both (and no set-point at all if they are too far apart)."""
    _, env = rig
    env.slew_raw = s = 500                                                   # 50 kPa a period, limit 300 kPa
    until = 10_000
    assert env._slew_window(9_000) == [(0, s)] * 2                           # no CMD yet since ARM
    env._sent_raw, env._held_until = (3 * s, 0), until
    assert env._slew_window(until - 150) == [(2 * s, 4 * s), (0, s)]          # the hold outlasts the answer
    assert env._slew_window(until) == [(0, s), (0, s)]                       # the ttl ran out: from 0
    assert env._slew_window(until + 50) == [(0, s), (0, s)]
    assert env._slew_window(until - 50) is None                              # 3 s vs 0: no common set-point
    env._sent_raw = (s + 3, 0)
    assert env._slew_window(until - 50) == [(3, s), (0, s)]                  # one valid from either base
    env._held_until = (5) & P.U32_MAX                                        # the device clock wraps
    assert env._slew_window((5 - 150) & P.U32_MAX) == [(3, 2 * s + 3), (0, s)]


def test_no_common_set_point_sends_a_ping_and_the_next_cmd_counts_from_zero(rig):
    emu, env = rig
    env.slew_raw = s = 500
    env.reset()
    ref = env._last[1].t_ms
    env._sent_raw, env._held_until = (3 * s, 0), (ref + 50) & P.U32_MAX     # the hold may end on the way
    cmds = len(emu.cmd_pressures())
    env.step(np.array([300.0, 0.0]))
    assert env.counters["skipped"] == 1 and any(isinstance(m, P.Ping) for _, _, m in list(env.link.sent)[-1:])
    env.step(np.array([300.0, 0.0]))                                       # that hold is over: from 0
    sent = [m for _, _, m in env.link.sent if isinstance(m, P.Cmd)]
    end = time.monotonic() + 1.0
    while len(emu.cmd_pressures()) < cmds + 1 and time.monotonic() < end:
        time.sleep(0.005)
    assert sent[-1].pressure == (s, 0) and emu.cmd_pressures()[cmds:] == [(s, 0)]   # one CMD for the two steps
    assert emu.snapshot()["slew_limited"] == 0
