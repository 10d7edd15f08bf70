"""Properties: whatever the policy outputs, no pressure above the user's limit is ever written on the
wire, and no two consecutive CMDs of one ARM differ by more than the slew limit (rows F1, F2)."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, example, given, settings, strategies as st

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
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


def _steps_per_arm(msgs) -> list[int]:
    """Largest change of any set-point between consecutive CMDs (the first from 0), per CMD, restarting at each ARM."""
    steps, prev = [], None
    for m in msgs:
        if isinstance(m, P.Arm):
            prev = (0, 0)
        elif isinstance(m, P.Cmd) and prev is not None:
            steps.append(max(abs(a - b) for a, b in zip(m.pressure, prev)))
            prev = m.pressure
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
        @example([(400.0, 400.0)] * 5)                       # reaches the limit through the slew limit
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
