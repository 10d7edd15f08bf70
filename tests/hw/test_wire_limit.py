"""Property: whatever the policy outputs, no pressure above the user's limit is ever written on the wire."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
from tracker_lite.hw.rig_env import open_rig_env

LIMIT_KPA = 200.0
LIMIT_RAW = 2000
wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                 st.sampled_from([np.nan, np.inf, -np.inf, 1e308, -1e308, 200.0, 200.04, 200.1, 1e-320, -0.0]),
                 st.floats(min_value=-10.0, max_value=400.0))
actions = st.lists(st.tuples(wild, wild), min_size=1, max_size=5)


def _wire_cmds(link) -> list[tuple[int, ...]]:
    return [m.pressure for _, _, m in link.sent if isinstance(m, P.Cmd)]


def test_no_pressure_above_the_limit_on_the_wire(emulators):
    emu = emulators()
    cfg = make_config("default", {"env.p_limit_kpa": LIMIT_KPA})
    env = open_rig_env(emu.path, cfg, log=lambda m: None)
    env.settle_s = 0.1
    safe = SafetyWrapper(env, log=lambda m: None)
    try:
        @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
        @given(actions)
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
    finally:
        safe.close()


@settings(max_examples=300, deadline=None)
@given(st.tuples(wild, wild))
def test_rig_conversion_never_exceeds_the_limit(a):
    raw = [P.pressure_cmd_to_wire(float(x), LIMIT_RAW) for x in a]
    assert all(0 <= r <= LIMIT_RAW for r in raw)
    for x, r in zip(a, raw):
        if not np.isfinite(x) or x <= 0:
            assert r == 0                                    # non-finite or negative -> vented muscle
