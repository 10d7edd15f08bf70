"""Every NACK reason of docs/protocol.md, produced by the emulator over a pty and reported by the host."""
from __future__ import annotations

import time

import pytest

from tracker_lite.envs.safety import SafeStateError
from tracker_lite.hw import protocol as P
from devices import DEVICES  # noqa: F401 - conftest runs the device tests on both devices
from tracker_lite.hw.rig_env import open_rig_env
from tracker_lite.hw.serial_link import Received, SerialLink

ARM_OK = P.Arm((3000, 3000), (-3500,), (5000,), (4000, 4000))


def reply_to(lk, seq, timeout=2.0):
    """The ACK or NACK answering `seq`."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ev = lk.get(deadline - time.monotonic())
        if isinstance(ev, Received) and isinstance(ev.frame.msg, (P.Ack, P.Nack)) and ev.frame.msg.ack_seq == seq:
            return ev.frame.msg
    pytest.fail(f"no ACK/NACK for seq {seq}")


@pytest.fixture
def link(emulators):
    emu = emulators()
    with SerialLink(emu.path) as lk:
        lk.handshake()
        yield emu, lk


def test_nack_1_cmd_while_vented(link):
    emu, lk = link
    seq, _ = lk.send(P.Cmd(250, emu.now_ms(), (1000, 0)))
    assert reply_to(lk, seq) == P.Nack(seq, P.CMD, P.R_NOT_ARMED)
    assert emu.snapshot()["applied"] == (0, 0)


def test_nack_2_stale_or_duplicate_seq(link):
    emu, lk = link
    assert isinstance(reply_to(lk, lk.send(ARM_OK)[0]), P.Ack)
    seq, _ = lk.send(P.Cmd(250, emu.now_ms(), (1000, 0)))
    lk._seq = seq                                   # replay the same seq (a USB hiccup resending)
    dup, _ = lk.send(P.Cmd(250, emu.now_ms(), (2000, 0)))
    assert reply_to(lk, dup) == P.Nack(seq, P.CMD, P.R_STALE_SEQ)
    assert emu.snapshot()["applied"] == (1000, 0)   # the stale set-point was not applied


def test_nack_3_value_out_of_range_vents_and_latches(link):
    emu, lk = link
    reply_to(lk, lk.send(ARM_OK)[0])
    seq, _ = lk.send(P.Cmd(250, emu.now_ms(), (4001, 0)))         # above the device ceiling (400 kPa)
    assert reply_to(lk, seq) == P.Nack(seq, P.CMD, P.R_OUT_OF_RANGE)
    snap = emu.snapshot()
    assert not snap["armed"] and snap["faults"] & P.F_CMD_RANGE


def test_cmd_between_limit_and_ceiling_is_clamped_not_refused(link):
    emu, lk = link
    reply_to(lk, lk.send(P.Arm((1500, 1500), (-3500,), (5000,), (4000, 4000)))[0])
    lk.send(P.Cmd(250, emu.now_ms(), (3999, 10)))
    time.sleep(0.02)
    assert emu.snapshot()["applied"] == (1500, 10)


def test_nack_4_fault_latched(link):
    emu, lk = link
    emu.inject(P.F_PRESSURE_SENSOR)
    seq, _ = lk.send(ARM_OK)
    assert reply_to(lk, seq) == P.Nack(seq, P.ARM, P.R_FAULT_LATCHED)
    emu.inject(0)
    assert isinstance(reply_to(lk, lk.send(ARM_OK)[0]), P.Ack)


def test_nack_5_limits_above_the_ceiling(link):
    emu, lk = link
    seq, _ = lk.send(P.Arm((4001, 3000), (-3500,), (5000,), (4000, 4000)))
    assert reply_to(lk, seq) == P.Nack(seq, P.ARM, P.R_ABOVE_CEILING)
    assert not emu.snapshot()["armed"]


def test_rig_env_reports_a_refused_arm_clearly(emulators, cfg):
    emu = emulators()
    emu.inject(P.F_ANGLE_SENSOR)
    env = open_rig_env(emu.path, cfg, log=lambda m: None)
    try:
        with pytest.raises(SafeStateError, match=r"NACK 4 \(fault latched\)") as info:
            env.reset()
        assert info.value.reason == "nack"
    finally:
        env.close()


def test_rig_env_refuses_a_user_limit_above_the_ceiling_before_arming(emulators):
    from tracker_lite.config import make_config
    emu = emulators(p_ceiling_kpa=250.0)
    with pytest.raises(ValueError, match="above the rig's ceiling 250 kPa"):
        open_rig_env(emu.path, make_config("default", {"env.p_limit_kpa": 300}), log=lambda m: None)
    assert not any(isinstance(m, P.Arm) for _, _, m in emu.received)


def test_a_not_armed_nack_says_whether_the_host_stalled_past_the_watchdog():
    """An armed rig that answers "not armed" disarmed itself: the message tells a stalled host from a device fault."""
    from types import SimpleNamespace

    from tracker_lite.hw import protocol as P
    from tracker_lite.hw.rig_env import RigEnv

    def hint(times):
        env = SimpleNamespace(link=SimpleNamespace(sent=[(t, k, None) for k, t in enumerate(times)]),
                              hello=SimpleNamespace(watchdog_ms=300))
        return RigEnv._disarmed_hint(env, P.Nack(9, P.CMD, P.R_NOT_ARMED))

    assert "sent nothing for 450 ms, more than the device's 300 ms watchdog: the host stalled" in hint([0.0, 0.1, 0.55])
    assert "within its 300 ms watchdog: a device fault vented it" in hint([0.0, 0.1, 0.2])
    env = SimpleNamespace(link=SimpleNamespace(sent=[]), hello=SimpleNamespace(watchdog_ms=300))
    assert RigEnv._disarmed_hint(env, P.Nack(9, P.CMD, P.R_STALE_SEQ)) == ""
