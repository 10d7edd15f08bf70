"""Every safe-state trigger of docs/protocol.md section 4 over a pty: vented, a clear message, data kept."""
from __future__ import annotations

import pytest

from faults import AT, SCENARIOS, STEPS, run_scenario

WORDS = {   # a word the operator's message must contain, per expected reason
    "telemetry_stopped": "no valid TELEM",
    "link_down": "vanished",
    "write_timeout": "not reading",
    "bad_frames": "bad frames",
    "device_reset": "rebooted",
    "fault": "fault 0x",
    "non_finite_action": "non-finite",
    "exception": "ZeroDivisionError",
    "interrupted": "Ctrl-C",
}


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_safe_state_trigger(name):
    spec = SCENARIOS[name]
    out = run_scenario(name)
    assert out.reason == spec["expect"], out
    if spec["expect"] is None:                       # isolated bad frames: dropped, counted, control goes on
        assert out.kept == STEPS and out.vented
        if "garbage" in name:                        # three junk bursts in 3 s of device time
            assert out.dropped >= 1
        return
    assert WORDS[out.reason] in out.message, out.message
    if name.startswith("--fault"):                   # scheduled by the emulator, ~5 steps after ARM
        assert 1 <= out.kept <= STEPS - 5
    else:                                            # nothing collected before the fault is lost
        assert out.kept in (AT, AT + 1, AT + 2, AT + 3)
    if "vanishes" in name:
        assert out.vented is None                    # the device is gone (on a rig: unpowered, exhausts open)
    else:
        assert out.vented is True
