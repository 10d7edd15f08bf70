"""SerialLink over a real pty: handshake, drop rules on the wire, port busy, vanish, write timeout."""
from __future__ import annotations

import os
import time

import pytest

from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import Emulator, ToyPlant
from faults import BAD_FRAMES, fill_output
from tracker_lite.hw.serial_link import (Down, LinkDownError, NoHelloError, PortBusyError,
                                         PortNotFoundError, Received, SerialLink, WriteTimeoutError)


def wait_for(link, pred, timeout=2.0):
    """First event satisfying `pred` within `timeout` s (fails the test otherwise)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        ev = link.get(deadline - time.monotonic())
        if ev is not None and pred(ev):
            return ev
    pytest.fail("expected event did not arrive")


def is_msg(kind):
    return lambda ev: isinstance(ev, Received) and isinstance(ev.frame.msg, kind)


@pytest.fixture
def link(emulators):
    emu = emulators()
    with SerialLink(emu.path) as lk:
        lk.handshake()
        yield emu, lk


def test_happy_path_hello_arm_cmd_vent(link):
    emu, lk = link
    assert lk.hello.boot_id == emu.fw.boot_id and (lk.hello.n, lk.hello.m) == (1, 2)
    seq, _ = lk.send(P.Arm((3000, 3000), (-3500,), (5000,), (2000, 2000)))
    ack = wait_for(lk, is_msg(P.Ack))
    assert ack.frame.msg == P.Ack(seq, P.ARM)
    for _ in range(5):
        telem = wait_for(lk, is_msg(P.Telem)).frame.msg
        cmd_seq, _ = lk.send(P.Cmd(250, telem.t_ms, (1000, 200)))
    telem = wait_for(lk, lambda ev: is_msg(P.Telem)(ev) and ev.frame.msg.last_cmd_seq == cmd_seq)
    assert telem.frame.msg.state == 1 and telem.frame.msg.faults == 0
    seq, _ = lk.send(P.Vent())
    assert wait_for(lk, is_msg(P.Ack)).frame.msg == P.Ack(seq, P.VENT)
    vented = wait_for(lk, lambda ev: is_msg(P.Telem)(ev) and ev.frame.msg.state == 0)
    assert vented.frame.msg.faults == P.F_VENT_REQUESTED
    assert emu.snapshot()["applied"] == (0, 0)


def test_sequence_numbers_increase_and_wrap(link):
    emu, lk = link
    lk._seq = 65534
    seqs = [lk.send(P.Ping())[0] for _ in range(3)]
    assert seqs == [65534, 65535, 0]


@pytest.mark.parametrize("reason", sorted(BAD_FRAMES))
def test_every_drop_rule_on_the_wire_keeps_the_link_running(link, reason):
    emu, lk = link
    wait_for(lk, is_msg(P.Telem))
    emu.write_raw(BAD_FRAMES[reason])
    before = lk.decoder.counts["ok"]
    wait_for(lk, is_msg(P.Telem))
    wait_for(lk, is_msg(P.Telem))
    assert lk.decoder.counts[reason] == 1 and lk.decoder.dropped == 1
    assert lk.decoder.counts["ok"] > before and lk.alive


def test_garbage_and_zero_runs_on_the_wire(link):
    emu, lk = link
    emu.write_raw(b"\x00" * 200 + os.urandom(300).replace(b"\x00", b"") + b"\x00" + b"\x00" * 30)
    wait_for(lk, is_msg(P.Telem))
    wait_for(lk, is_msg(P.Telem))
    assert lk.alive and lk.decoder.counts["empty"] >= 200
    assert 1 <= lk.decoder.dropped <= 2           # the junk ends in one delimiter: one bad frame (oversize)


def test_boot_log_before_hello_is_discarded():
    emu = Emulator(ToyPlant(), speed=5)
    try:
        emu.write_raw(b"ets Jun  8 2016 00:22:57\r\nrst:0x1 (POWERON_RESET),boot:0x13\r\n" * 20)
        emu.start()
        with SerialLink(emu.path) as lk:
            assert lk.handshake().boot_id == emu.fw.boot_id
    finally:
        emu.close()


def test_second_host_on_the_same_port_fails_with_port_busy(link):
    emu, lk = link
    with pytest.raises(PortBusyError, match="port busy") as info:
        SerialLink(emu.path)
    assert emu.path in str(info.value)
    assert lk.alive                                # the first host is unaffected


def test_missing_port_says_what_to_do(tmp_path):
    with pytest.raises(PortNotFoundError, match="tracker-lite ports"):
        SerialLink(str(tmp_path / "ttyACM9"))


def test_no_hello_within_the_wait():
    emu = Emulator(ToyPlant(), speed=5)            # never started: a port that is not a rig
    try:
        with SerialLink(emu.path) as lk:
            t0 = time.monotonic()
            with pytest.raises(NoHelloError, match="no HELLO"):
                lk.handshake(timeout=0.5)
            assert 0.45 < time.monotonic() - t0 < 1.5
    finally:
        emu.close()


def test_device_vanishing_ends_the_link_with_an_event(link):
    emu, lk = link
    emu.vanish()
    ev = wait_for(lk, lambda ev: isinstance(ev, Down))
    assert "returned no data" in str(ev.error) or "read failed" in str(ev.error) or isinstance(ev.error, OSError)
    assert not lk.alive
    with pytest.raises(LinkDownError):
        lk.send(P.Ping())


def test_write_timeout_when_the_device_stops_reading(link):
    emu, lk = link
    emu.set_reading(False)
    fill_output(emu.path)
    took = []
    with pytest.raises(WriteTimeoutError, match="not reading"):
        for _ in range(100):
            t0 = time.monotonic()
            try:
                lk.send(P.Ping())
            finally:
                took.append(time.monotonic() - t0)
    assert max(took) <= 2 * 0.050, took[-3:]       # no write blocks beyond 2 x the 50 ms write timeout


def test_reconnect_waits_for_hello_and_the_operator_and_never_arms(emulators, tmp_path):
    stable = tmp_path / "finger-rig"               # like /dev/serial/by-id/...
    first = emulators()
    stable.symlink_to(first.path)
    lk = SerialLink(str(stable))
    try:
        lk.handshake()
        old = lk.hello.boot_id
        first.vanish()
        wait_for(lk, lambda ev: isinstance(ev, Down))
        second = emulators(seed=1)
        stable.unlink()
        stable.symlink_to(second.path)
        asked = []
        assert lk.reconnect(lambda q: asked.append(q) or True, retry_s=0.05, give_up_s=5) is True
        assert lk.hello.boot_id == second.fw.boot_id != old
        assert "Re-arm" in asked[0] and not second.snapshot()["armed"]
        assert lk.reconnect(lambda q: False, retry_s=0.05, give_up_s=5) is False
        assert not second.snapshot()["armed"]
    finally:
        lk.close()


def test_esp32_reset_on_open_boot_log_then_hello(emulators):
    emu = emulators()
    with SerialLink(emu.path) as lk:                # the open "reset" the board: boot log, then HELLO
        emu.write_raw(b"ESP-ROM:esp32s3-20210327\r\nrst:0x1 (POWERON),boot:0x8 (SPI_FAST_FLASH_BOOT)\r\n"
                      b"\x00\x00load:0x3fce3818,len:0x508\r\n")
        emu.reboot()
        hello = lk.handshake()
        assert hello.boot_id == emu.fw.boot_id
        assert lk.decoder.dropped >= 1             # the log was dropped (and counted), not raised
