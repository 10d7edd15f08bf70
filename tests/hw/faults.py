"""The fault matrix of reference/reliability.md section 9: one check per row, each asserting its outcome.

A row's check injects its fault (into an emulated rig over a real pty, a file in a temporary
folder, a learner update, an input file) and asserts what the row promises: the safe state, who
vented (the host's VENT as the device saw it, or the device's own watchdog / range / sensor
check), the time from injection to vented against the row's bound, the data kept and the
message. It returns a `Row` with the figures; tests/hw/test_matrix.py runs every row and
`python -m tests.fault_report` prints them. Test code only: nothing in tracker_lite imports it.

Times are device milliseconds (the emulator's clock, which slows down rather than jumps when the
test machine is busy), from the moment of injection to the first moment the muscles went to
exhaust as the firmware recorded it (`Firmware.vent_log`), read right after the host's safe
state. Rows where the host's own reaction is timed run at speed 1 (device time = wall time, so
a busy test machine does not shrink the host's budget); the others at speed 2: the device's 300 ms
watchdog is then 150 ms of wall time, short enough that a host that could not send VENT is still
caught quickly, long enough that a test machine under a load of 5-7 on 2 cores does not starve the
host past it (at speed 5, 60 ms of wall time, it did).
"""
from __future__ import annotations

import errno
import os
import struct
import tempfile
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import ToyPlant
from devices import Emulator, Firmware   # the device selected by devices.use_device (test_matrix)
from tracker_lite.files import load_npz
from tracker_lite.hw.rig_env import open_rig_env
from tracker_lite.run.replay import ChunkWriter, Replay

AT = 5          # step at which a link fault is injected
STEPS = 30      # steps of a scenario without a safe state
SPEED = 2.0
ACTION = np.array([100.0, 20.0])
PERIOD_MS, WATCHDOG_MS, TTL_MS = 100, 300, 250
T1_STEPS = 200  # TELEM->CMD latencies T1's p99 is taken over (20 s): 2 above it


def _frame(mtype: int = P.TELEM, payload: bytes | None = None, ver: int = P.VERSION, crc_xor: int = 0,
           seq: int = 1) -> bytes:
    """A delimited frame built by hand (so it can break one rule at a time); default: a valid TELEM."""
    payload = payload if payload is not None else struct.pack("<IBHHhHH", 1, 1, 0, 0, 0, 0, 0)
    body = struct.pack("<BBH", ver, mtype, seq) + payload
    return P.cobs_encode(body + struct.pack("<I", (zlib.crc32(body) ^ crc_xor) & 0xFFFFFFFF)) + b"\x00"


GOOD_FRAME = _frame()
# One frame per drop rule of docs/protocol.md section 2.3, device -> host, for n = 1, m = 2.
BAD_FRAMES = {
    "crc": _frame(crc_xor=1),
    "cobs": b"\x05\x01\x02\x00",                                   # COBS code runs past the end
    "oversize": P.cobs_encode(struct.pack("<BBH", 1, 2, 0) + b"\x01" * 70) + b"\x00",
    "undersize": P.cobs_encode(b"\x01\x02\x03") + b"\x00",
    "version": _frame(ver=P.VERSION + 1),
    "type": _frame(mtype=0x7F, payload=b""),
    "length": _frame(payload=b"\x01\x02\x03"),
}


def fill_output(path: str, quiet_s: float = 0.03) -> int:
    """Fill the host->device pty buffer from a second fd until it stays full for `quiet_s`."""
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
    total, full_since = 0, None
    try:
        while full_since is None or time.monotonic() - full_since < quiet_s:
            try:
                total += os.write(fd, b"\x00" * 4096)
                full_since = None
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                    raise
                full_since = full_since or time.monotonic()
                time.sleep(0.002)
        return total
    finally:
        os.close(fd)


def write_as_host(path: str, data: bytes) -> None:
    """Bytes into the host->device direction from a second fd (a proxy replaying frames)."""
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


# ----------------------------------------------------------------------------- results

@dataclass
class Row:
    """What one row's check saw. `ms_to_safe` is device ms from injection to vented (None: nothing to vent)."""
    row: str
    fault: str
    outcome: str
    vented_by: str = "-"
    ms_to_safe: float | None = None
    bound_ms: float | None = None
    kept: str = "-"
    message: str = ""

    def check_bound(self) -> None:
        if self.bound_ms is not None:
            assert self.ms_to_safe is not None, f"{self.row}: no time to safe measured"
            assert self.ms_to_safe <= self.bound_ms, f"{self.row}: {self.ms_to_safe:.0f} ms > bound {self.bound_ms:.0f} ms"


@dataclass
class Drive:
    """One emulated episode with a fault injected at step `at`."""
    reason: str | None = None
    message: str = ""
    kept: int = 0                        # steps the loop completed
    on_disk: int = 0                     # transitions read back from the replay files the run wrote
    truncated: bool = False
    t_inject_ms: int | None = None
    host_ms_to_safe: float | None = None  # device ms from the injection to the host's safe state (wall x speed)
    vents: list | None = None            # [(device ms, cause)] at or after injection; None: device gone
    snapshot: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    safe_counters: dict = field(default_factory=dict)
    dropped: dict = field(default_factory=dict)
    sent: list = field(default_factory=list)         # host -> device messages (the host's own record)
    replies: list = field(default_factory=list)      # device -> host non-TELEM messages
    step_s: list = field(default_factory=list)       # wall duration of each step
    timing: dict = field(default_factory=dict)
    latencies_s: list = field(default_factory=list)  # TELEM arrival -> CMD (or PING) written, per step
    logs: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)

    @property
    def ms_to_vent(self) -> float | None:
        if not self.vents or self.t_inject_ms is None:
            return None
        return float(self.vents[0][0] - self.t_inject_ms)

    @property
    def vented_by(self) -> str:
        if self.vents is None:
            return "device gone (unpowered: exhausts open)"
        if not self.vents:
            return "none"
        if len(self.vents) == 1 or self.t_inject_ms is None:
            return self.vents[0][1]
        return ", then ".join(f"{c} at {t - self.t_inject_ms} ms" for t, c in self.vents[:2])


def constant(k: int, obs: np.ndarray) -> np.ndarray:
    return ACTION


def drive(inject: Callable | None = None, *, policy: Callable = constant, speed: float = SPEED,
          steps: int = STEPS, at: int = AT, emu_kw: dict | None = None, cfg_over: dict | None = None,
          after: Callable | None = None, plant=None, setup: Callable | None = None) -> Drive:
    """Arm a fresh emulated rig through SafetyWrapper(RigEnv) (`setup(emu, env)` first, if given), run `policy`,
    call `inject(emu, env, safe)` before step `at`, stop at the first safe state; then read who vented, and when."""
    out = Drive()
    cfg = make_config("default", cfg_over or {})
    emu = Emulator(plant or ToyPlant(), speed=speed, seed=0, **(emu_kw or {})).start()
    env = None
    disk = tempfile.TemporaryDirectory(prefix="tl-drive-")
    rows: list[dict] = []                # written after the loop (the collector's writer thread keeps fsync out of it)
    try:
        env = open_rig_env(emu.path, cfg, log=out.logs.append)
        env.settle_s = 0.1
        if setup is not None:
            setup(emu, env)
        safe = SafetyWrapper(env, log=out.logs.append)
        try:
            with safe:
                obs, _ = safe.reset()
                rows.append(_replay_row(obs, np.zeros(2), first=True))
                for k in range(steps):
                    if k == at:
                        out.t_inject_ms, t_inject = emu.mark()[0], time.monotonic()
                        if inject is not None:
                            inject(emu, env, safe)
                    a = policy(k, obs)
                    t0 = time.perf_counter()
                    obs, _, _, truncated, info = safe.step(a)
                    out.step_s.append(time.perf_counter() - t0)
                    if truncated:
                        out.truncated = True
                        if out.t_inject_ms is not None:
                            out.host_ms_to_safe = (time.monotonic() - t_inject) * 1000.0 * speed
                        out.reason, out.message = info["safe_state"], info["safe_state_message"]
                        break
                    out.kept += 1
                    rows.append(_replay_row(obs, info.get("action_applied_kpa", a) / 300.0))
                out.vents = _await_vent(emu, out.t_inject_ms, speed) if out.reason else []
                out.snapshot = emu.snapshot() if emu.master is not None else {}
                if after is not None:
                    after(emu, env, safe, out)
        except (KeyboardInterrupt, ZeroDivisionError, SafeStateError):
            out.reason, out.message = safe.events[0] if safe.events else ("?", "")
            out.vents = _await_vent(emu, out.t_inject_ms, speed)
            out.snapshot = emu.snapshot() if emu.master is not None else {}
        _note_host_stall(emu, env, speed)
        out.counters, out.safe_counters = dict(env.counters), dict(safe.counters)
        out.dropped = {k: v for k, v in env.link.decoder.counts.items() if v and k not in ("ok", "before_hello")}
        out.sent = [m for _, _, m in env.link.sent]
        out.timing = env.timing()
        out.latencies_s = list(env.latencies_s)
    finally:
        writer = ChunkWriter(Replay(Path(disk.name) / "episodes"), 16)  # the replay path the collector uses
        for row in rows:
            writer.add(row)
        writer.flush()                           # on the safe state too: what was collected is kept
        chunks = [load_npz(f) for f in sorted((Path(disk.name) / "episodes").glob("*.npz"))]
        out.on_disk = sum(len(c["obs"]) - int(c["is_first"].sum()) for c in chunks)
        disk.cleanup()
        if env is not None:
            env._end_reconnect()
            env.link.close()
        out.replies = list(emu.replies)
        emu.close()
    return out


def _replay_row(obs: np.ndarray, action: np.ndarray, first: bool = False) -> dict:
    """One replay row of `obs` (targets and tau zero: the rows only have to reach the disk)."""
    z = np.zeros(1, np.float32)
    return {"obs": np.asarray(obs, np.float32), "action": np.asarray(action, np.float32), "reward": np.float32(0.0),
            "target": z, "tau": np.zeros(6, np.float32), "tau_prev": np.zeros(6, np.float32),
            "is_first": bool(first), "is_last": False}


STALLS: list[str] = []   # host stalls that fired the device's watchdog, as drive() saw them (test_row retries)


def _note_host_stall(emu, env, speed: float) -> None:
    """Record it when the device vented on its watchdog after the host sent nothing for longer than the watchdog.

    That is the watchdog doing its job while the test machine starved the host's process (2 loaded cores can
    hold it back 150 ms, the 300 ms watchdog at SPEED); a row that fails only then is retried, so the fault
    under test, not the machine's load, decides the row.
    """
    if not hasattr(emu, "vents_after") or getattr(emu, "master", 1) is None or env is None:
        return
    if not any(c == "device watchdog" for _, c in emu.vents_after(0)):
        return
    times = [t for t, _, _ in env.link.sent]
    gap_s = max((b - a for a, b in zip(times, times[1:])), default=0.0)
    if gap_s * speed * 1000.0 > emu.fw.watchdog_ms:
        STALLS.append(f"the host sent nothing for {gap_s * 1000:.0f} ms of wall time and the device's watchdog fired")


def _await_vent(emu: Emulator, t_ms: int | None, speed: float) -> list | None:
    """The device's vents since `t_ms`, read as soon as there is one (up to watchdog + 2 periods)."""
    if emu.master is None:
        return None
    if t_ms is None:
        return []
    deadline = time.monotonic() + (emu.fw.watchdog_ms + 2 * PERIOD_MS) / 1000.0 / speed + 0.5
    while time.monotonic() < deadline:
        vents = emu.vents_after(t_ms)
        if vents:
            return vents
        time.sleep(0.002)
    return []


def _kept(d: Drive) -> str:
    assert d.on_disk == d.kept, f"{d.kept} steps ran but {d.on_disk} transitions reached the disk"
    return f"{d.on_disk} transitions on disk"


def link_row(row: str, fault: str, d: Drive, bound: float | None, outcome: str | None = None) -> Row:
    r = Row(row, fault, outcome or (f"S: {d.reason}" if d.reason else "ran on"), d.vented_by, d.ms_to_vent,
            bound, _kept(d), d.message)
    r.check_bound()
    return r


def _assert_safe(d: Drive, reason: str, word: str, *, by: tuple[str, ...] | None = None,
                 then: str | None = None) -> None:
    """The safe state `reason` with `word` in its message; the first vent by one of `by`, and `then` among them."""
    assert d.reason == reason, (d.reason, d.message, d.logs[-3:])
    assert word in d.message, d.message
    assert d.truncated or reason in ("interrupted", "exception", "operator_stop")
    if then is not None:
        assert any(c == then for _, c in d.vents or []), f"no {then!r} among the device's vents {d.vents}"
    if by is not None:
        assert d.vents, f"the device never vented after the injection ({d.snapshot})"
        assert d.vents[0][1] in by, f"vented by {d.vents[0][1]!r}, expected one of {by}"
    if d.vents is not None and d.snapshot:
        assert not d.snapshot["armed"]
    assert d.kept >= AT, f"transitions before the fault were lost: {d.kept}"
    assert d.on_disk == d.kept, f"{d.kept} steps ran but {d.on_disk} transitions reached the disk"


# ----------------------------------------------------------------------------- link rows (L)

def row_l1() -> Row:
    d = drive(lambda emu, env, safe: emu.write_raw(BAD_FRAMES["crc"]))
    assert d.reason is None and d.kept == STEPS, d.message
    assert d.dropped.get("crc") == 1 and sum(d.dropped.get(r, 0) for r in P.DROP_REASONS) == 1
    return Row("L1", "single flipped bit in a frame", "dropped, crc counter +1, control went on", "-", None, None,
               _kept(d), f"dropped {d.dropped}")


def row_l2() -> Row:
    d = drive(lambda emu, env, safe: emu.write_raw(BAD_FRAMES["crc"] * 12), speed=1.0)
    _assert_safe(d, "bad_frames", "burst of bad frames", by=("host VENT",))
    assert d.dropped.get("crc") == 12
    return link_row("L2", "burst of CRC errors (12 in one period)", d, 2 * PERIOD_MS)


def row_l3() -> Row:
    """The garbage reaches the host: written once the port is open (the open flushes what came before), before
    the host's first PING asks for HELLO."""
    from tracker_lite.hw.serial_link import SerialLink
    from tracker_lite.hw.rig_env import RigEnv
    emu = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    try:
        link = SerialLink(emu.path, log=lambda m: None)
        try:
            emu.write_raw(b"ets Jun  8 2016 00:22:57\r\nrst:0x1 (POWERON_RESET),boot:0x13\r\n" * 20
                          + os.urandom(64) + b"\x00")
            end = time.monotonic() + 2.0
            while link.decoder.dropped == 0 and time.monotonic() < end:
                time.sleep(0.005)
            dropped = link.decoder.dropped
            assert dropped >= 1, "the garbage never reached the host"
            hello = link.handshake(2.0)
            env = RigEnv(link, 300.0, (-25.0, 40.0), log=lambda m: None)
            assert hello.boot_id == emu.fw.boot_id and not env.armed
            time.sleep(0.05)
            assert not emu.snapshot()["armed"] and not any(isinstance(m, P.Arm) for _, _, m in emu.received)
        finally:
            link.close()
    finally:
        emu.close()
    return Row("L3", "boot log / garbage before HELLO", "garbage ignored, HELLO accepted, stays DISARMED",
               "- (never armed)", None, None, "-", f"{dropped} garbage frame(s) dropped before the HELLO")


def row_l4() -> Row:
    telem = P.encode(P.Telem(1, 1, 0, 0, (0,), (0, 0)), 9)
    d = drive(lambda emu, env, safe: emu.write_raw(telem[:len(telem) // 2]))
    assert d.reason is None and d.kept == STEPS, d.message
    assert sum(d.dropped.get(r, 0) for r in P.DROP_REASONS) == 1, d.dropped
    return Row("L4", "truncated frame, missing 0x00", "dropped at the next delimiter, the next frame parsed", "-",
               None, None, _kept(d), f"dropped {d.dropped}")


def row_l5() -> Row:
    d = drive(lambda emu, env, safe: emu.write_raw(BAD_FRAMES["oversize"] + BAD_FRAMES["length"] + b"\x01" * 300))
    assert d.reason is None and d.kept == STEPS, d.message
    assert d.dropped.get("oversize", 0) >= 1 and d.dropped.get("length") == 1
    return Row("L5", "oversized frame / length field lies", "dropped, resync, counters +1, no exception",
               "-", None, None, _kept(d), f"dropped {d.dropped}")


def row_l6() -> Row:
    d = drive(lambda emu, env, safe: emu.write_raw(b"\x00" * 200))
    assert d.reason is None and d.kept == STEPS, d.message
    assert d.dropped.get("empty", 0) >= 200 and not any(d.dropped.get(r) for r in P.DROP_REASONS)
    return Row("L6", "runs of 0x00 / empty frames", "ignored (counted as empty, not as errors)", "-", None, None,
               _kept(d), f"empty frames {d.dropped['empty']}")


def row_l7() -> Row:
    """An earlier CMD's seq replayed with 300 kPa on both muscles: NACK 2 (stale) for that very frame, the 300 kPa
    never applied (the pressures the device reports stay at the host's 100 / 20 kPa), the host's safe state."""
    old, seen = [], []

    def replay(emu, env, safe):
        old.append(next(seq for _, seq, m in env.link.sent if isinstance(m, P.Cmd)))
        write_as_host(emu.path, P.encode(P.Cmd(TTL_MS, emu.now_ms(), (3000, 3000)), old[0]))

    def watch(k, obs):
        seen.append(obs[2:4].copy())
        return ACTION
    d = drive(replay, policy=watch, speed=1.0)
    _assert_safe(d, "nack", "NACK 2 (stale", by=("host VENT",))
    nacks = [m for m in d.replies if isinstance(m, P.Nack)]
    assert [(m.ack_seq, m.ack_type, m.reason) for m in nacks] == [(old[0], P.CMD, P.R_STALE_SEQ)], nacks
    assert max(float(p[0]) for p in seen) < 150.0 and max(float(p[1]) for p in seen) < 50.0, seen[-3:]
    return link_row("L7", "old-seq CMD replayed", d, 2 * PERIOD_MS, "NACK 2 (stale) for the replayed seq, its 300 kPa "
                    "never applied; host S")


def row_l8() -> Row:
    msgs = []
    for kw in (dict(proto_version=P.VERSION - 1), dict(fw_version=1)):
        emu = Emulator(ToyPlant(), speed=SPEED, seed=0, **kw).start()
        try:
            try:
                open_rig_env(emu.path, make_config(), log=lambda m: None, hello_timeout=1.0)
            except Exception as e:  # noqa: BLE001 - the row asserts on the type and message
                msgs.append(str(e))
                assert type(e).__name__ == "ProtocolMismatchError", repr(e)
            else:
                raise AssertionError(f"{kw}: a mismatched device was accepted")
            assert not any(isinstance(m, P.Arm) for _, _, m in emu.received)
        finally:
            emu.close()
    assert all("protocol mismatch" in m for m in msgs)
    return Row("L8", "wrong protocol version / old firmware", "E 'protocol mismatch', ARM refused (never sent)",
               "- (never armed)", None, None, "-", msgs[0])


def row_l9() -> Row:
    silent_s = 2.5                                # longer than a handshake attempt: the loop must retry

    def reconnect(emu, env, safe, d):
        time.sleep(silent_s)
        emu.set_silent(False)                     # the rig talks again; nobody has touched the host
        t0, end = time.monotonic(), time.monotonic() + 10.0
        while env._back is None and time.monotonic() < end:
            time.sleep(0.01)
        d.extra["back_ms"] = (time.monotonic() - t0) * 1000.0
        d.extra["found"] = env._back is not None and not emu.snapshot()["armed"]   # found, still vented
        d.extra["vent_rx"] = [t for t, _, m in emu.received if isinstance(m, P.Vent) and t >= d.t_inject_ms]
        safe.acknowledge()                       # the operator: takes that HELLO; the next reset arms
        safe.reset()
        d.extra["after"] = not safe.step(ACTION)[3]
    d = drive(lambda emu, env, safe: emu.set_silent(True), speed=1.0, steps=AT + 5, after=reconnect)
    _assert_safe(d, "telemetry_stopped", "no valid TELEM", by=("ttl", "host VENT", "device watchdog"))
    # the host's own VENT arrived (as the device received it: its 301 ms watchdog may have vented first)
    assert d.extra["vent_rx"], "the host's VENT never reached the device"
    host_ms = d.extra["vent_rx"][0] - d.t_inject_ms
    assert host_ms <= WATCHDOG_MS + PERIOD_MS, f"the host's VENT came {host_ms} ms after the telemetry stopped"
    assert d.extra["found"], "the reconnect loop did not find the rig by itself"
    assert any(ln.startswith("rig: looking for the rig") for ln in d.logs) and any("rig: back at" in ln for ln in d.logs)
    assert d.extra["after"], "the operator's re-arm after the reconnect did not drive the rig"
    return link_row("L9", "telemetry stops (2.5 s)", d, WATCHDOG_MS + PERIOD_MS,
                    f"S: telemetry_stopped (host VENT at {host_ms} ms <= {WATCHDOG_MS + PERIOD_MS}), episode truncated; "
                    f"the reconnect loop found the rig {d.extra['back_ms']:.0f} "
                    f"ms after it spoke again, vented; re-armed only by the operator")


def row_l11() -> Row:
    def wait_nack(emu, env, safe, d):
        end = time.monotonic() + 1.5
        while time.monotonic() < end and not any(isinstance(m, P.Nack) for m in emu.replies):
            time.sleep(0.01)
        d.extra["fed"] = [t for t, _, m in emu.received if isinstance(m, (P.Cmd, P.Ping))]
    d = drive(lambda emu, env, safe: emu.delay_host_frames(400), speed=1.0, steps=AT + 8, after=wait_nack)
    _assert_safe(d, "fault", "watchdog", by=("ttl",), then="device watchdog")
    late = [m for m in d.replies if isinstance(m, P.Nack)]
    assert late and all(m.ack_type == P.CMD and m.reason in (P.R_STALE_SEQ, P.R_NOT_ARMED) for m in late), late
    # the bound on the device's own rule: its watchdog disarms 301 ms after the last CMD or PING that reached it
    # (the ttl, at most 250 ms after the TELEM a CMD answers, vents before it by construction)
    t_wd = next(t for t, c in d.vents if c == "device watchdog")
    last = max(t for t in d.extra["fed"] if t <= t_wd)
    assert t_wd - last == 301, (t_wd, last, d.vents)
    first = Row("L11", "all host frames delayed 400 ms (a stalled USB stack)", "ttl vents the muscles, the "
                "watchdog disarms 301 ms after the last frame that arrived, the late CMDs are refused; host S",
                d.vented_by, float(t_wd - last), 301, _kept(d), d.message)
    first.check_bound()
    d = drive(lambda emu, env, safe: emu.delay_host_frames(400, once=True), speed=1.0, steps=AT + 8)
    _assert_safe(d, "nack", "NACK 2 (stale", by=("host VENT",))
    # bound: the CMD held back is written up to a period after the injection, reaches the device 400 ms
    # later and is NACKed; the host vents within a period of the NACK (401 ms on a quiet host, 502 once
    # on a starved CI host against a bound of one period in all)
    return [first, link_row("L11", "one CMD delayed 400 ms (overtaken)", d, 400 + 2 * PERIOD_MS,
                            "the late CMD is NACK 2 (stale), never applied; host S")]


def row_l12() -> Row:
    """The USB cable pulled mid-episode (the pty closed), then a rig plugged in again under the same stable path
    (a /dev/serial/by-id link): the host's safe state, its background loop finding the new rig without arming
    it, the operator's acknowledge taking that HELLO, and the next reset arming the new rig."""
    logs: list[str] = []
    first = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    second = None
    with tempfile.TemporaryDirectory(prefix="tl-byid-") as d:
        stable = Path(d) / "usb-rig-if00"
        stable.symlink_to(first.path)
        env = open_rig_env(str(stable), make_config(), log=logs.append)
        env.settle_s = 0.1
        safe = SafetyWrapper(env, log=logs.append)
        try:
            safe.reset()
            for _ in range(AT):
                safe.step(ACTION)
            first.vanish()
            for _ in range(10):
                *_, truncated, info = safe.step(ACTION)
                if truncated:
                    break
            assert truncated and info["safe_state"] == "link_down" and "vanished" in info["safe_state_message"], info
            second = Emulator(ToyPlant(), speed=SPEED, seed=1).start()          # plugged in again
            stable.unlink()
            stable.symlink_to(second.path)
            end = time.monotonic() + 10.0
            while not any(ln.startswith("rig: back at") for ln in logs) and time.monotonic() < end:
                time.sleep(0.02)
            back = next((ln for ln in logs if ln.startswith("rig: back at")), None)
            assert back is not None, logs[-4:]                  # found by the host's own background loop
            assert not any(isinstance(m, P.Arm) for _, _, m in second.received), "re-armed without the operator"
            safe.acknowledge()                                  # the operator: takes the HELLO the loop found
            assert env.boot_id == second.fw.boot_id and not second.snapshot()["armed"]
            safe.reset()
            assert second.snapshot()["armed"] and sum(isinstance(m, P.Arm) for _, _, m in second.received) == 1
        finally:
            env._end_reconnect()
            env.link.close()
            first.close()
            if second is not None:
                second.close()
    return Row("L12", "USB unplug (pty closed), then replugged under the same by-id path", "E 'vanished', S; the "
               "background loop finds the rig, nothing arms until the operator", "device gone (unpowered: exhausts "
               "open)", None, None, f"{AT} transitions", back[:110])


def row_l13() -> Row:
    """A reset vents the valves at once (the device's own doing); the host must notice the new boot_id from the next
    TELEM and stop, never re-arming: its safe state within 2 periods of device time after the reset."""
    d = drive(lambda emu, env, safe: emu.reboot())
    _assert_safe(d, "device_reset", "rebooted", by=("device reset",))
    assert sum(isinstance(m, P.Arm) for m in d.sent) == 1 and not d.snapshot["armed"]   # never re-armed
    assert d.host_ms_to_safe is not None and d.host_ms_to_safe <= 2 * PERIOD_MS, d.host_ms_to_safe
    r = Row("L13", "ESP32 reset (new boot_id)", "E 'rebooted', no auto re-arm; the host stops at the first TELEM "
            "of the new boot", d.vented_by, d.host_ms_to_safe, 2 * PERIOD_MS, _kept(d), d.message)
    r.check_bound()
    return r


def row_l14() -> Row:
    from tracker_lite.hw.serial_link import PortBusyError, SerialLink
    emu = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    try:
        with SerialLink(emu.path) as first:
            first.handshake()
            before = len(emu.received)
            try:
                SerialLink(emu.path)
            except PortBusyError as e:
                msg = str(e)
            else:
                raise AssertionError("a second host opened the port")
            assert "port busy" in msg and emu.path in msg and first.alive
            assert len(emu.received) == before                   # the second host wrote nothing
    finally:
        emu.close()
    return Row("L14", "port held by another process", "E 'port busy' naming the port; nothing written",
               "- (never armed)", None, None, "-", msg)


def row_l15() -> Row:
    """The device stops reading and the pty fills: the host's write times out at 50 ms (every step within 2 x 50 ms),
    the host vents (best effort) and stops; the device's ttl and its 300 ms watchdog vent on their own."""
    for attempt in range(2):
        d = drive(lambda emu, env, safe: (emu.set_reading(False), fill_output(emu.path)), speed=1.0)
        _assert_safe(d, "write_timeout", "not reading", by=("ttl", "device watchdog", "host VENT"))
        blocked = max(d.step_s[AT:])
        # 51 ms when the host gets the CPU; one attempt more, because the suite's two other shards can keep this
        # process off both cores past the bound (108 ms seen once), which says nothing about the write's timeout
        if blocked <= 2 * 0.050:
            break
    assert blocked <= 2 * 0.050, f"the control loop blocked {blocked * 1000:.0f} ms (write timeout 50 ms)"
    return link_row("L15", "device stops reading (host writes block)", d, WATCHDOG_MS + PERIOD_MS,
                    f"S: write_timeout; longest step {blocked * 1000:.0f} ms (<= 2 x the 50 ms write timeout)")


def row_l16() -> Row:
    from tracker_lite.hw.serial_link import NoHelloError
    emu = Emulator(ToyPlant(), speed=SPEED)            # never started: a port that is not a rig
    try:
        t0 = time.monotonic()
        try:
            open_rig_env(emu.path, make_config(), log=lambda m: None, hello_timeout=0.5)
        except NoHelloError as e:
            msg = str(e)
        else:
            raise AssertionError("a port without HELLO was accepted")
        assert "no HELLO" in msg and time.monotonic() - t0 < 2.0
        assert not any(isinstance(m, P.Arm) for _, _, m in emu.received)
    finally:
        emu.close()
    return Row("L16", "wrong port (never sends HELLO)", "E 'no HELLO', stays DISARMED", "- (never armed)",
               None, None, "-", msg)


def row_l10() -> Row:
    """The host process frozen (SIGSTOP) mid-episode: only the device's watchdog can vent."""
    import select
    import signal
    import subprocess
    import sys
    emu = Emulator(ToyPlant(), speed=1.0, seed=0).start()
    proc = subprocess.Popen([sys.executable, os.path.join(os.path.dirname(__file__), "host_proc.py"), emu.path, "40"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 20.0
        while not any(ln.startswith(f"step {AT}") for ln in lines):
            assert time.monotonic() < deadline and proc.poll() is None, lines
            if select.select([proc.stdout], [], [], 0.5)[0]:
                lines.append(proc.stdout.readline().strip())
        proc.send_signal(signal.SIGSTOP)
        t_ms = emu.mark()[0]
        end = time.monotonic() + 2.0                 # the ttl vents first; wait for the watchdog's own
        while time.monotonic() < end and "device watchdog" not in [c for _, c in emu.vents_after(t_ms)]:
            time.sleep(0.002)
        vents = emu.vents_after(t_ms)
        snap = emu.snapshot()
        fed = [t for t, _, m in emu.received if isinstance(m, (P.Cmd, P.Ping))]   # the frames that feed it
        proc.send_signal(signal.SIGCONT)
        out, _ = proc.communicate(timeout=20)
        lines += out.splitlines()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.kill()
            proc.wait()
        emu.close()
    assert vents and vents[0][1] in ("ttl", "device watchdog") and "device watchdog" in [c for _, c in vents], vents
    assert not snap["armed"] and snap["faults"] & P.F_WATCHDOG              # FAULT(watchdog) latched
    t_wd = next(t for t, c in vents if c == "device watchdog")
    last = max(t for t in fed if t <= t_wd)
    # the matrix: "sim vents at 300 ms": the first ms more than 300 ms after the last CMD or PING it received
    assert t_wd - last == 301, (t_wd, last, vents)
    safe_line = next(ln for ln in lines if ln.startswith("SAFE"))
    kept = int(next(ln for ln in lines if ln.startswith("kept")).split()[1])
    assert kept >= AT + 1 and proc.returncode == 0, lines[-5:]
    r = Row("L10", "host frozen (SIGSTOP) mid-episode", "device vents at its watchdog, 301 ms after the last CMD it "
            "received; FAULT(watchdog) latched; the host, resumed, reports it",
            ", then ".join(f"{c} at {t - t_ms} ms" for t, c in vents[:2]), float(t_wd - last), 301,
            f"{kept} transitions", safe_line.split(" ", 2)[-1])
    r.check_bound()
    return r


# ----------------------------------------------------------------------------- firmware rows (F)

def row_f1() -> Row:
    d = drive(policy=lambda k, obs: np.array([1e9, -5.0]) if k >= AT else ACTION, steps=AT + 6)
    assert d.reason is None, d.message
    limit = P.pressure_limit_to_wire(make_config().env.p_limit_kpa)
    cmds = [m.pressure for m in d.sent if isinstance(m, P.Cmd)]
    assert max(max(p) for p in cmds) == limit and min(min(p) for p in cmds) == 0 and d.safe_counters["clamped"] >= 1
    fw = Firmware()                                                      # the device clamps on its own
    fw.handle(1, P.Arm((1500, 1500), (-1000,), (1000,), (4000, 4000)), 0)
    fw.handle(2, P.Cmd(250, 0, (3999, 10)), 0)
    assert fw.applied(1) == (1500, 10)
    assert fw.handle(3, P.Cmd(250, 0, (4001, 0)), 1) == [P.Nack(3, P.CMD, P.R_OUT_OF_RANGE)] and not fw.armed
    return Row("F1", "CMD above p_max / negative", f"host clamps (counter {d.safe_counters['clamped']}); device "
               "clamps independently; above the ceiling NACK 3 + vent", "-", None, None, _kept(d),
               f"max on the wire {max(max(p) for p in cmds) / 10:g} kPa = the limit")


def row_f2() -> Row:
    d = drive(policy=lambda k, obs: np.array([300.0, 0.0]) if k >= AT else np.zeros(2), steps=AT + 6,
              cfg_over={"env.rate_limit_kpa_s": 1000.0})
    assert d.reason is None, d.message
    cmds = [m.pressure for m in d.sent if isinstance(m, P.Cmd)]
    steps = [max(abs(a - b) for a, b in zip(p, q)) for p, q in zip(cmds[1:], cmds[:-1])]
    arm = next(m for m in d.sent if isinstance(m, P.Arm))
    assert arm.slew == (1000, 1000) and max(steps) == 1000 and cmds[-1][0] == 3000      # a ramp: 100 kPa a period
    assert d.safe_counters["rate_limited"] >= 1 and d.snapshot["slew_limited"] == 0
    from tracker_lite.users.profile import FORMAT, VERSION, validate
    from tracker_lite.users.ranges import apply_profile
    ramp = {"command_kpa": [0.0, 300.0], "pressure_kpa": [0.1, 299.5], "angle_deg": [20.0, 45.0]}
    prof = validate({"format": FORMAT, "version": VERSION, "user": "ann", "created_at": "2026-12-13T08:00:00Z",
                     "rig": {"kind": "rig", "port": "x"}, "rest_angle_deg": 20.0, "zero_offset_deg": 0.5,
                     "reachable_range_deg": [-20.0, 45.0], "p_limit_kpa": [300.0, 300.0], "device_ceiling_kpa": 400.0,
                     "hysteresis_deg": [5.0, 6.0], "measured": {"ramps": [{"muscle": "flexor", "up": ramp, "down": ramp}]},
                     "history": [], "rate_limit_kpa_s": 600.0})
    emu = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    try:
        env = open_rig_env(emu.path, apply_profile(make_config(), prof), log=lambda m: None)
        try:
            env.reset()
            assert next(m for _, _, m in emu.received if isinstance(m, P.Arm)).slew == (600, 600)
        finally:
            env.close()
    finally:
        emu.close()
    fw = Firmware()                                                      # the device limits on its own
    fw.handle(1, P.Arm((3000, 3000), (-1000,), (1000,), (1000, 1000)), 0)
    fw.handle(2, P.Cmd(250, 0, (3000, 0)), 0)
    assert fw.applied(1) == (1000, 0) and fw.slew_limited == 1
    return Row("F2", "slew exceeds the limit (0 -> p_max step)", f"ramp limited both sides (host counter "
               f"{d.safe_counters['rate_limited']}, device counter +1 on a raw jump)", "-", None, None, _kept(d),
               f"CMD flexor {[p[0] / 10 for p in cmds[AT:AT + 4]]} kPa, slew 100 kPa per period; a profile's "
               f"600 kPa/s reaches ARM as 60 kPa")


def row_f3() -> Row:
    d = drive(lambda emu, env, safe: emu.sensor_fault("offset", 50.0))
    _assert_safe(d, "fault", "angle out of the armed range", by=("device range check",))
    return link_row("F3", "angle beyond the calibrated range", d, 2 * PERIOD_MS, "device vents, FAULT(ROM); host S")


def _sweep(k: int, obs: np.ndarray) -> np.ndarray:
    return np.array([150.0 + 150.0 * np.sin(k / 2.0), 20.0])


def _stuck_with_noise(emu: Emulator, env, noise_deg: float) -> None:
    """The angle sticks on the device; the host reads it with `noise_deg` of white noise on top (a stuck IMU whose
    noise goes on)."""
    emu.sensor_fault("stuck")
    rng, read = np.random.default_rng(7), env._obs

    def noisy(telem, prev):
        obs = read(telem, prev)
        obs[0] += noise_deg * rng.standard_normal()
        return obs
    env._obs = noisy


def _glove(noise_deg: float) -> tuple[Callable, Callable]:
    """(setup, set_noise): the host reads the ToyPlant's angle with a glove's `noise_deg` of white noise on top;
    set_noise(x) changes it (a stuck IMU whose noise stops, or goes on smaller)."""
    rng, noise = np.random.default_rng(11), [noise_deg]

    def setup(emu, env):
        read = env._obs

        def noisy(telem, prev):
            obs = read(telem, prev)
            obs[0] += noise[0] * rng.standard_normal()
            return obs
        env._obs = noisy
    return setup, lambda x: noise.__setitem__(0, x)


def row_f4() -> list[Row]:
    rows = []
    d = drive(lambda emu, env, safe: emu.inject(P.F_ANGLE_SENSOR))
    _assert_safe(d, "fault", "angle sensor invalid", by=("device sensor check",))
    rows.append(link_row("F4", "angle sensor invalid (flag)", d, 2 * PERIOD_MS, "device vents, FAULT(sensor); host S"))
    # the rig's calibrated response as users.ranges.apply_profile would put a user's in the config: the emulator's
    # ToyPlant moves 0.1 deg per kPa of pressure difference; declared with a 25 kPa dead zone per muscle (above the
    # PID's 20 kPa floor, so a muscle at the floor is not co-contraction) and 2 deg of hysteresis (its 0.3 s lag)
    toy = {"env.response_gain_deg_per_kpa": 0.1, "env.response_dead_kpa": 25.0, "env.response_hysteresis_deg": 2.0,
           "env.response_rest_deg": 0.0, "env.response_extensor_gain_deg_per_kpa": 0.1,
           "env.response_extensor_dead_kpa": 25.0}
    d = drive(lambda emu, env, safe: emu.sensor_fault("stuck"), policy=_sweep, cfg_over=toy)
    _assert_safe(d, "sensor_frozen", "looks frozen", by=("host VENT",))
    rows.append(link_row("F4", "angle sensor stuck while the pressures swing", d, 1000 + PERIOD_MS,
                         "S within 1 s (+ the period the host vents in)"))
    for noise in (0.03, 0.05):                   # stuck, with the sensor's noise still on it
        d = drive(lambda emu, env, safe, noise=noise: _stuck_with_noise(emu, env, noise), policy=_sweep, cfg_over=toy)
        _assert_safe(d, "sensor_frozen", "looks frozen", by=("host VENT",))
        rows.append(link_row("F4", f"angle stuck with {noise:g} deg of noise while the pressures swing", d,
                             1000 + PERIOD_MS))
    from tracker_lite.control.pid import PIDController, PIDGains
    pid = PIDController(PIDGains(), 1, 2, 300.0)
    d = drive(lambda emu, env, safe: emu.sensor_fault("stuck"), policy=lambda k, obs: pid.act(obs, np.array([30.0, 0.0])),
              steps=AT + 40, cfg_over=toy)
    _assert_safe(d, "sensor_frozen", "looks frozen", by=("host VENT",))
    rows.append(link_row("F4", "angle stuck mid-run under the PID (it winds up slowly)", d, 1000 + PERIOD_MS))
    # a glove read with 0.5 deg of noise, declared by its calibration: at steady pressure the commands say nothing,
    # a live reading keeps its noise over 60 periods, a stuck one (its noise down to 0.05 deg) loses it
    glove = {**toy, "env.response_noise_deg": 0.5}
    setup, _ = _glove(0.5)
    d = drive(setup=setup, steps=60, cfg_over=glove)
    assert d.reason is None and d.kept == 60, d.message
    setup, set_noise = _glove(0.5)
    d = drive(lambda emu, env, safe: (emu.sensor_fault("stuck"), set_noise(0.05)), setup=setup, steps=AT + 30,
              cfg_over=glove)
    _assert_safe(d, "sensor_frozen", "0.50 deg of noise", by=("host VENT",))
    rows.append(link_row("F4", "glove reading (0.5 deg noise) stuck, 0.05 deg left, at steady pressure", d,
                         1200 + 2 * PERIOD_MS,
                         "S within the 1.2 s noise window (+ the period it starts in, the period the host vents in)"))
    d = drive(lambda emu, env, safe: emu.sensor_fault("stale"), speed=1.0)
    _assert_safe(d, "sensor_stale", "stopped updating", by=("host VENT",))
    # bound: the device's first repeated sample comes within 2 periods of the injection; the host checks
    # every TELEM it reads (not only those it answers) and is given one period to vent
    rows.append(link_row("F4", "reading stops updating (stale sample repeated)", d, 3 * PERIOD_MS))
    wide = {"task.angle_min_deg": -25.0, "task.angle_max_deg": 90.0, **toy}   # armed range -35..100 deg
    d = drive(lambda emu, env, safe: emu.sensor_fault("offset", 20.0), cfg_over=wide)   # a jump inside it
    _assert_safe(d, "sensor_jump", "jumped 20", by=("host VENT",))
    assert not d.snapshot["faults"] & P.F_ANGLE_RANGE                 # the device's range check did not fire
    rows.append(link_row("F4", "angle reading jumps 20 deg in a period at steady pressure (inside the range)", d,
                         2 * PERIOD_MS))
    return rows


def row_f5() -> Row:
    d = drive(lambda emu, env, safe: emu.sensor_fault("leak", 250.0))
    _assert_safe(d, "fault", "over-pressure", by=("device over-pressure check",))
    return link_row("F5", "pressure over the cap with valves closed (leak)", d, 2 * PERIOD_MS,
                    "device vents, FAULT(over-pressure); host S")


def row_f6() -> Row:
    def stop(emu, env, safe):
        safe.trip("operator_stop", "the operator pressed stop")
        env.link.send(P.Cmd(TTL_MS, emu.now_ms(), (1000, 0)))             # a CMD after the stop: refused
    d = drive(stop, speed=1.0)
    _assert_safe(d, "operator_stop", "pressed stop", by=("host VENT",))
    assert any(isinstance(m, P.Nack) and m.reason == P.R_NOT_ARMED for m in d.replies)
    return link_row("F6", "soft e-stop (VENT) mid-motion", d, PERIOD_MS, "vented < 1 period; latched (CMD -> NACK 1) "
                    "until the operator's ARM")


def row_f7() -> Row:
    from tracker_lite.hw.serial_link import Received, SerialLink
    emu = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    try:
        emu.inject(P.F_PRESSURE_SENSOR)
        env = open_rig_env(emu.path, make_config(), log=lambda m: None)
        try:
            try:
                env.reset()
            except SafeStateError as e:
                msg = str(e)
            else:
                raise AssertionError("ARM with a persisting fault was accepted")
        finally:
            env.link.close()
        assert "NACK 4 (fault latched)" in msg and not emu.snapshot()["armed"]
        emu.inject(0)
        with SerialLink(emu.path) as lk:                     # a CMD older than the ARM's stream: refused
            lk.handshake()
            lk._seq = 100
            lk.send(P.Arm((3000, 3000), (-3500,), (5000,), (2000, 2000)))
            lk._seq = 50
            seq, _ = lk.send(P.Cmd(TTL_MS, emu.now_ms(), (1000, 0)))
            deadline = time.monotonic() + 2.0
            nack = None
            while nack is None and time.monotonic() < deadline:
                ev = lk.get(0.1)
                if isinstance(ev, Received) and isinstance(ev.frame.msg, P.Nack) and ev.frame.msg.ack_seq == seq:
                    nack = ev.frame.msg
        assert nack is not None and nack.reason == P.R_STALE_SEQ and emu.snapshot()["applied"] == (0, 0)
    finally:
        emu.close()
    return Row("F7", "ARM with a latched fault / CMD not of this ARM", "NACK 4 / NACK 2, stays vented",
               "- (never armed)", None, None, "-", msg)


# ----------------------------------------------------------------------------- timing rows (T)

def row_t1() -> Row:
    stop = threading.Event()

    def hog():                                   # a learner in pure Python: holds the GIL in 5 ms slices
        x = 0
        while not stop.is_set():
            for i in range(10_000):
                x += i * i

    t = threading.Thread(target=hog, daemon=True)
    t.start()
    steps = T1_STEPS
    try:                                         # real time: the rig's period, ttl and watchdog as they are (at speed 2
        d = drive(steps=steps, speed=1.0)        # a 150 ms stall of the starved process is the watchdog's 300 ms)
    finally:
        stop.set()
        t.join()
    assert d.reason is None and d.kept == steps, d.message
    limit = P.pressure_limit_to_wire(make_config().env.p_limit_kpa)
    assert max(max(m.pressure) for m in d.sent if isinstance(m, P.Cmd)) <= limit
    assert d.snapshot["slew_limited"] == 0 and not d.snapshot["faults"]       # never unsafe, nothing cut
    tm = d.timing
    # the bound: each CMD leaves within its period of the TELEM it answers;
    # over 200 steps the p99 is all but the 2 slowest; a later one is a missed step, counted (T2: the safe state)
    assert tm["n"] == steps and tm["p99_ms"] <= PERIOD_MS, tm
    # "> period -> missed-step counter": every step answered more than the host's period (100 ms of its own clock)
    # late is counted (5 ms either side is left to the clocks: the counter reads its clock just before the write
    # the latency ends at)
    lat = np.array(d.latencies_s) * 1000.0
    assert lat.size == steps
    assert int((lat > PERIOD_MS + 5).sum()) <= d.counters["overruns"] <= int((lat > PERIOD_MS - 5).sum()), \
        (d.counters, np.sort(lat)[-3:])
    return Row("T1", "learner hogs the GIL (busy Python thread)", f"never unsafe; TELEM->CMD p99 {tm['p99_ms']:.1f} ms "
               f"(<= {PERIOD_MS} ms) over {tm['n']} steps, max "
               f"{tm['max_ms']:.1f} ms; late TELEMs {d.counters['late_telem']}, overruns {d.counters['overruns']}",
               "-", None, None, _kept(d), "")


def row_t2() -> Row:
    def slow(k, obs):
        if k >= AT:
            time.sleep(0.15)                     # a step that overruns its 100 ms period
        return ACTION
    d = drive(policy=slow, speed=1.0, steps=AT + 6)
    _assert_safe(d, "overrun", "late", by=("host VENT", "ttl"))
    assert d.counters["overruns"] == 3 and d.counters["late_skipped"] >= 1, d.counters

    # one late step: its action was computed from a TELEM a newer one has replaced, so it is skipped (a PING holds
    # the device on the CMD before), counted, and never sent against the newer TELEM with a fresh ttl
    late = np.array([140.0, 20.0])

    def once(k, obs):
        if k == AT:
            time.sleep(0.15)
            return late
        return ACTION
    one = drive(policy=once, speed=1.0, steps=AT + 6)
    assert one.reason is None and one.kept == AT + 6, one.message
    assert one.counters["late_skipped"] == 1 and one.counters["skipped"] == 1 and one.counters["overruns"] == 1
    late_raw = tuple(P.pressure_cmd_to_wire(float(x), P.pressure_limit_to_wire(300.0)) for x in late)
    cmds = [m for m in one.sent if isinstance(m, P.Cmd)]
    assert all(tuple(m.pressure) != late_raw for m in cmds), "the late action went out"
    assert len(cmds) == AT + 5, len(cmds)            # every step but the skipped one sent its CMD
    return link_row("T2", "control step overruns (150 ms of 100)", d, 3 * 250 + PERIOD_MS,
                    f"a late step skipped (PING, counted: {one.counters['late_skipped']}) and never sent against a "
                    f"newer TELEM; 3 late steps in a row -> S: overrun")


def wall_clock_uses(source: str) -> list[str]:
    """Every use of the wall clock in `source`: time.time / time.time_ns under any alias of the module,
    `from time import time` (or time_ns) under any name, datetime's now / utcnow / today."""
    import ast
    tree = ast.parse(source)
    aliases, names, found = set(), set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            aliases |= {a.asname or a.name for a in node.names if a.name == "time"}
        elif isinstance(node, ast.ImportFrom) and node.module == "time":
            for a in node.names:
                if a.name in ("time", "time_ns"):
                    names.add(a.asname or a.name)
                    found.append(f"from time import {a.name}")
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in ("time", "time_ns") and \
                isinstance(node.value, ast.Name) and node.value.id in aliases:
            found.append(f"{node.value.id}.{node.attr} (line {node.lineno})")
        elif isinstance(node, ast.Attribute) and node.attr in ("now", "utcnow", "today"):
            found.append(f".{node.attr} (line {node.lineno})")
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in names:
            found.append(f"{node.func.id}() (line {node.lineno})")
    return found


def row_t3() -> Row:
    real = time.time

    def jump(emu, env, safe):
        time.time = lambda: real() - 3600.0          # the wall clock steps back an hour (NTP, a date change)
        emu.set_silent(True)                         # ... and a deadline must still expire on time
    try:
        d = drive(jump, speed=1.0, steps=AT + 6)
    finally:
        time.time = real
    _assert_safe(d, "telemetry_stopped", "no valid TELEM", by=("ttl", "host VENT", "device watchdog"))
    import inspect
    from tracker_lite.envs import plausibility, safety
    from tracker_lite.hw import rig_env, serial_link
    for mod in (rig_env, serial_link, safety, plausibility):
        uses = wall_clock_uses(inspect.getsource(mod))
        assert not uses, (mod.__name__, uses)
    return link_row("T3", "wall clock jumps back 1 h, then telemetry stops", d, WATCHDOG_MS + PERIOD_MS,
                    "deadlines unaffected (monotonic): S on time")


# ----------------------------------------------------------------------------- the matrix

ALL_ROWS = ("L1 L2 L3 L4 L5 L6 L7 L8 L9 L10 L11 L12 L13 L14 L15 L16 F1 F2 F3 F4 F5 F6 F7 T1 T2 T3 "
            "D1 D2 D3 D4 D5 D6 M1 M2 M3 M4 M5 I1 I2 I3 I4 I5 I6 I7 I8").split()


def rows() -> dict[str, Callable[[], Row | list[Row]]]:
    """Every row of reference/reliability.md section 9, in its order: id -> check."""
    import faults_data as D
    return {
        "L1": row_l1, "L2": row_l2, "L3": row_l3, "L4": row_l4, "L5": row_l5, "L6": row_l6, "L7": row_l7,
        "L8": row_l8, "L9": row_l9, "L10": row_l10, "L11": row_l11, "L12": row_l12, "L13": row_l13,
        "L14": row_l14, "L15": row_l15, "L16": row_l16,
        "F1": row_f1, "F2": row_f2, "F3": row_f3, "F4": row_f4, "F5": row_f5, "F6": row_f6, "F7": row_f7,
        "T1": row_t1, "T2": row_t2, "T3": row_t3,
        **D.ROWS,
    }
