"""The device-side rules (docs/protocol.md section 4), without a pty (clock and frames in) and over one,
against both devices: the Python emulator and the C firmware (tests/hw/devices.py)."""
from __future__ import annotations

import pytest

from tracker_lite.hw import protocol as P
from devices import DEVICES, Firmware  # noqa: F401 - DEVICES: conftest runs every test on both


@pytest.fixture(autouse=True)
def _each_device(device):
    """Firmware() and emulators() make the device under test."""

ARM = P.Arm((3000, 3000), (-1000,), (1000,), (4000, 4000))


def armed(now=0):
    fw = Firmware()
    assert fw.handle(10, ARM, now) == [P.Ack(10, P.ARM)]
    return fw


def test_boots_vented_disarmed_with_a_new_boot_id():
    a, b = Firmware(), Firmware()
    assert not a.armed and a.applied(0) == (0, 0) and a.boot_id != b.boot_id


def test_cmd_clamped_to_the_armed_limit_and_held_for_its_ttl():
    fw = armed()
    assert fw.handle(11, P.Cmd(250, 0, (3500, 100)), 0) == []
    assert fw.applied(249) == (3000, 100)
    assert fw.applied(250) == (0, 0) and fw.armed          # ttl over: muscles vent, still armed
    assert fw.last_cmd_seq == 11


def test_watchdog_vents_and_latches_until_the_next_arm():
    fw = armed()
    fw.handle(11, P.Cmd(250, 0, (1000, 0)), 0)
    fw.check(300, (0,), (0, 0))
    assert fw.armed
    fw.check(301, (0,), (0, 0))
    assert not fw.armed and fw.faults == P.F_WATCHDOG
    assert fw.telem(400, (0,), (0, 0)).faults == P.F_WATCHDOG
    assert fw.handle(12, ARM, 500) == [P.Ack(12, P.ARM)] and fw.faults == 0


def test_ping_feeds_the_watchdog_and_answers_hello_when_vented():
    fw = Firmware()
    assert isinstance(fw.handle(1, P.Ping(), 0)[0], P.Hello)
    fw = armed()
    assert fw.handle(11, P.Ping(), 250) == [P.Ack(11, P.PING)]
    fw.check(500, (0,), (0, 0))
    assert fw.armed


def test_angle_outside_the_armed_range_vents():
    fw = armed()
    fw.check(100, (1001,), (0, 0))
    assert not fw.armed and fw.faults & P.F_ANGLE_RANGE


def test_over_pressure_vents():
    fw = armed()
    fw.check(100, (0,), (3201, 0))
    assert not fw.armed and fw.faults & P.F_OVERPRESSURE


def test_vent_acks_and_sets_the_vent_bit():
    fw = armed()
    assert fw.handle(11, P.Vent(), 50) == [P.Ack(11, P.VENT)]
    assert not fw.armed and fw.faults == P.F_VENT_REQUESTED


def test_arm_with_an_empty_range_is_refused():
    fw = Firmware()
    for lo, hi in ((1000, 1000), (1001, 1000)):
        assert fw.handle(10, P.Arm((3000, 3000), (lo,), (hi,), (4000, 4000)), 0) == [P.Nack(10, P.ARM, P.R_OUT_OF_RANGE)]
    assert not fw.armed


def test_cmd_with_a_ttl_of_0_or_above_1000_is_refused_vents_and_latches():
    for ttl in (0, 1001, 65535):
        fw = armed()
        assert fw.handle(11, P.Cmd(ttl, 0, (1000, 0)), 0) == [P.Nack(11, P.CMD, P.R_OUT_OF_RANGE)]
        assert not fw.armed and fw.faults == P.F_CMD_RANGE and fw.applied(1) == (0, 0)
    fw = armed()
    assert fw.handle(11, P.Cmd(1000, 0, (1000, 0)), 0) == [] and fw.applied(999) == (1000, 0)


def test_a_sensor_found_invalid_vents_and_arm_is_refused_while_it_stays():
    for bit in (P.F_ANGLE_SENSOR, P.F_PRESSURE_SENSOR):
        fw = armed()
        fw.conditions = bit
        fw.check(100, (0,), (0, 0))
        assert not fw.armed and fw.faults == bit
        assert fw.handle(11, ARM, 150) == [P.Nack(11, P.ARM, P.R_FAULT_LATCHED)]
        fw.conditions = 0
        fw.check(200, (0,), (0, 0))
        assert fw.handle(12, ARM, 250) == [P.Ack(12, P.ARM)] and fw.faults == 0


def test_the_arm_seq_starts_a_new_command_stream():
    fw = armed()
    fw.handle(500, P.Cmd(250, 0, (1000, 0)), 0)
    assert fw.handle(3, ARM, 10) == [P.Ack(3, P.ARM)]                  # a restarted host counts from 0 again
    assert fw.handle(3, P.Cmd(250, 10, (1000, 0)), 10) == [P.Nack(3, P.CMD, P.R_STALE_SEQ)]   # not newer than its ARM
    assert fw.handle(4, P.Cmd(250, 10, (1000, 0)), 10) == [] and fw.last_cmd_seq == 4


def test_frame_errors_vent_only_above_8_within_1_s():
    fw = Firmware(watchdog_ms=5000)                            # a watchdog that stays out of the way
    fw.handle(10, ARM, 0)
    for t in range(8):
        fw.rx_error(t)
    assert fw.armed                                            # 8 are tolerated
    fw.rx_error(999)
    assert not fw.armed and fw.faults == P.F_FRAME_ERRORS     # the 9th within 1 s of the first
    fw = Firmware(watchdog_ms=5000)
    fw.handle(10, ARM, 0)
    for t in (0, 100, 200, 300, 400, 500, 600, 700):
        fw.rx_error(t)
    fw.rx_error(1000)                                          # the first is 1000 ms old: 8 in the window
    assert fw.armed


def test_seq_must_be_newer_modulo_wrap():
    fw = Firmware()
    fw.handle(65534, ARM, 0)
    assert fw.handle(65535, P.Cmd(250, 0, (1, 1)), 0) == []
    assert fw.handle(0, P.Cmd(250, 0, (2, 2)), 0) == []             # wrapped, newer
    assert fw.handle(65535, P.Cmd(250, 0, (3, 3)), 0) == [P.Nack(65535, P.CMD, P.R_STALE_SEQ)]
    assert fw.applied(1) == (2, 2)


def test_frame_error_burst_vents():
    fw = armed()
    for t in range(9):
        fw.rx_error(t)
    assert not fw.armed and fw.faults & P.F_FRAME_ERRORS


def test_slew_limit_of_the_arm_both_ways_from_what_the_valve_holds():
    fw = Firmware()
    fw.handle(10, P.Arm((3000, 3000), (-1000,), (1000,), (500, 200)), 0)
    fw.handle(11, P.Cmd(250, 0, (3000, 3000)), 0)
    assert fw.applied(1) == (500, 200) and fw.slew_limited == 1
    fw.handle(12, P.Cmd(250, 100, (3000, 0)), 100)
    assert fw.applied(101) == (1000, 0)
    fw.handle(13, P.Cmd(250, 400, (3000, 0)), 400)          # the ttl had vented it: ramps again from 0
    assert fw.applied(401) == (500, 0)


def test_an_arm_without_a_slew_limit_is_refused():
    fw = Firmware()
    assert fw.handle(10, P.Arm((3000, 3000), (-1000,), (1000,), (0, 200)), 0) == [P.Nack(10, P.ARM, P.R_OUT_OF_RANGE)]
    assert not fw.armed


def test_ttl_counts_from_the_telem_the_cmd_answers():
    fw = armed()
    assert fw.handle(11, P.Cmd(250, 0, (1000, 0)), 200) == []       # 200 ms old on arrival: held 50 ms more
    assert fw.applied(249) == (1000, 0) and fw.applied(250) == (0, 0)
    assert fw.handle(12, P.Cmd(250, 0, (1000, 0)), 251) == [P.Nack(12, P.CMD, P.R_STALE_SEQ)]
    assert fw.handle(13, P.Cmd(250, 400, (1000, 0)), 300) == [P.Nack(13, P.CMD, P.R_STALE_SEQ)]  # from the future
    fw.check(301 + 300, (0,), (0, 0))
    assert not fw.armed and fw.faults == P.F_WATCHDOG         # refused CMDs do not feed the watchdog


def test_vent_log_tells_who_vented_and_when():
    fw = armed()
    fw.handle(11, P.Cmd(250, 0, (1000, 0)), 0)
    fw.handle(12, P.Vent(), 40)
    fw.handle(13, ARM, 100)
    fw.handle(14, P.Cmd(250, 100, (1000, 0)), 100)
    fw.check(400, (0,), (0, 0))
    assert fw.armed
    fw.check(401, (0,), (0, 0))                                # ttl at 350, then the watchdog at 401
    assert fw.vent_log == [(40, "host VENT"), (350, "ttl"), (401, "device watchdog")]


def test_watchdog_has_1_ms_resolution_after_a_cmd_or_a_ping():
    fw = armed()
    fw.handle(11, P.Cmd(250, 137, (1000, 0)), 137)
    assert fw.watchdog_due() == 137 + 301
    fw.expire(137 + 300)
    assert fw.armed
    fw.expire(137 + 301)
    assert not fw.armed and fw.vent_log[-1] == (137 + 301, "device watchdog")
    fw = armed()
    fw.handle(11, P.Ping(), 263)
    fw.expire(263 + 300)
    assert fw.armed
    fw.expire(263 + 301)
    assert not fw.armed and fw.faults == P.F_WATCHDOG


def test_arm_refused_while_over_pressure_is_measured():
    fw = armed()
    fw.check(100, (0,), (3201, 0))                             # 20.1 kPa above the 300 kPa limit
    assert not fw.armed and fw.faults & P.F_OVERPRESSURE
    assert fw.handle(12, ARM, 150) == [P.Nack(12, P.ARM, P.R_FAULT_LATCHED)] and not fw.armed
    fw.check(200, (0,), (3200, 0))                             # back to 20.0 kPa above: may arm
    assert fw.handle(13, ARM, 250) == [P.Ack(13, P.ARM)] and fw.armed and fw.faults == 0


def _vent_after_last_valid(emulators, last: P.Message):
    """Arm the device over a pty, send `last` (a CMD or a PING) and nothing after; return
    (device ms the last valid frame arrived, [(device ms, cause)] of the vents after it)."""
    import time
    from tracker_lite.hw.serial_link import SerialLink
    emu = emulators()
    with SerialLink(emu.path) as lk:
        lk.handshake()
        lk.send(ARM)
        end = time.monotonic() + 2.0
        while not emu.snapshot()["armed"] and time.monotonic() < end:
            time.sleep(0.002)
        if isinstance(last, P.Cmd):
            last = P.Cmd(last.ttl_ms, emu.now_ms(), last.pressure)
        seq, _ = lk.send(last)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            got = [t for t, s, m in emu.received if s == seq]
            vents = emu.vents_after(got[0]) if got else []
            if any(c == "device watchdog" for _, c in vents):
                return got[0], vents
            time.sleep(0.005)
    raise AssertionError(f"no watchdog vent: {emu.snapshot()}")


def test_watchdog_vents_within_301_ms_of_device_time_after_the_last_cmd(emulators):
    t, vents = _vent_after_last_valid(emulators, P.Cmd(1000, 0, (500, 0)))      # a ttl longer than the watchdog
    wd = next(v for v, c in vents if c == "device watchdog")
    assert 300 < wd - t <= 301, vents


def test_watchdog_vents_within_301_ms_of_device_time_after_the_last_ping(emulators):
    t, vents = _vent_after_last_valid(emulators, P.Ping())
    assert vents[0][1] == "device watchdog" and 300 < vents[0][0] - t <= 301, vents
