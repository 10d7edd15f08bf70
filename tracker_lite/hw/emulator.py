"""A device emulator: the project's simulator behind a pseudo-terminal, speaking docs/protocol.md.

`Firmware` holds the device-side rules of docs/protocol.md section 4 with no I/O (frames and a
clock in, messages out). `Emulator` puts it on the master side of a pty, runs its clock
`speed` times faster than wall time, steps a plant (the simulator) once per period, and can
inject faults. The slave side (`Emulator.path`, e.g. /dev/pts/7) is a real serial device to
pyserial, so the host code under test is the code that drives a real rig.

Device-side choices where docs/protocol.md leaves room (documented here, tested in tests/hw):
- ARM is refused with NACK 4 while a fault *condition* persists: a sensor invalid, or the last
  measured pressure more than 20 kPa above the ARM's own `p_limit` (the over-pressure check would
  vent at once); latched history bits (watchdog, vent requested, ...) are cleared by ARM.
- A successful ARM starts a new command stream: the next CMD only has to be newer than the
  ARM's own seq, so a restarted host (seq from 0) can drive the rig after its ARM.
- CMD is acknowledged by TELEM's `last_cmd_seq`, not by ACK. A CMD with a pressure above
  `p_ceiling`, or `ttl_ms` of 0 or above 1000, is NACK 3, sets fault 0x0040 and vents.
- A CMD whose `ref_t_ms` is more than `ttl_ms` old, or ahead of the device clock, is NACK 2 and
  does not feed the watchdog; an accepted one holds until `ref_t_ms + ttl_ms`.
- Each set-point moves at most the ARM's `slew` from the pressure the valve holds at that moment
  (`slew_limited` counts the CMDs that were cut); an ARM with a slew of 0 is NACK 3.
- `vent_log` records every moment the muscles went to exhaust while armed, with its cause
  ("host VENT", "device watchdog", "ttl", ...), in device ms: tests read who vented, and when.
- PING while armed is answered with ACK (and feeds the watchdog); while vented with HELLO.
- More than 8 bad frames within 1 s of device time sets fault 0x0080 and vents.
- The watchdog and the ttl have 1 ms resolution: the watchdog fires at the first device ms more
  than `watchdog_ms` after the last valid CMD or PING (301 ms for 300), the valves hold a CMD
  until the ms before `ref_t_ms + ttl_ms`. `Emulator` wakes at the watchdog's due time and, when
  bytes or a tick are handled later than a due time, fires the timer at its own ms first (a
  discrete-event device: nothing observable happens between the two).
- Device time advances one period per tick (see `Emulator.now_ms`): with `speed` X a tick comes
  every period / X of wall time, so the firmware's 300 ms watchdog is 300 / X ms of wall time.
  The plant is stepped once per tick with what the valves hold at the tick.
"""
from __future__ import annotations

import collections
import os
import random
import select
import threading
import time
import tty
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from . import protocol as P
from ..envs import make_env

FAULT_MODES = ("none", "bitflip", "garbage", "stall", "silent", "reset")
FW_VERSION = 2
RX_ERROR_LIMIT, RX_ERROR_WINDOW_MS = 8, 1000
OVERPRESSURE_MARGIN_RAW = 200   # 20 kPa above p_limit measured -> vent
VENT_CAUSES = {
    P.F_VENT_REQUESTED: "host VENT",
    P.F_WATCHDOG: "device watchdog",
    P.F_ANGLE_RANGE: "device range check",
    P.F_OVERPRESSURE: "device over-pressure check",
    P.F_ANGLE_SENSOR: "device sensor check",
    P.F_PRESSURE_SENSOR: "device sensor check",
    P.F_CMD_RANGE: "device command check",
    P.F_FRAME_ERRORS: "device frame-error check",
}


class Plant(Protocol):
    """What the emulator needs from a simulator: pressures in, sensor readings out."""
    n: int
    m: int
    period_s: float

    def step(self, pressure_kpa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply (m,) kPa for one period; return (angle_deg (n,), pressure_kpa (m,))."""


class EnvPlant:
    """Adapts a tracker-lite simulator env (obs = [angle (n), velocity (n), pressure (m)])."""

    def __init__(self, env, seed: int | None = None):
        self.env = env
        self.n, self.m, self.period_s = env.n_joints, env.n_muscles, env.period_s
        self.obs, _ = env.reset(seed=seed)

    def step(self, pressure_kpa):
        self.obs, *_ = self.env.step(np.asarray(pressure_kpa, dtype=np.float64))
        n = self.n
        return self.obs[:n], self.obs[2 * n:]


class ToyPlant:
    """A first-order finger for codec and link tests: angle follows (p_flex - p_ext) / 10."""

    def __init__(self, tau_s: float = 0.3, period_s: float = 0.1):
        self.n, self.m, self.period_s = 1, 2, period_s
        self.a = period_s / (tau_s + period_s)
        self.angle = 0.0
        self.pressure = np.zeros(2)

    def step(self, pressure_kpa):
        p = np.clip(np.asarray(pressure_kpa, dtype=np.float64), 0, None)
        self.pressure += 0.7 * (p - self.pressure)
        self.angle += self.a * ((self.pressure[0] - self.pressure[1]) / 10.0 - self.angle)
        return np.array([self.angle]), self.pressure.copy()


@dataclass
class Firmware:
    """Device-side rules of docs/protocol.md section 4; no I/O, times in device ms."""

    n: int = 1
    m: int = 2
    period_ms: int = 100
    watchdog_ms: int = 300
    p_ceiling: tuple[int, ...] = (4000, 4000)
    rng: random.Random = field(default_factory=random.Random)

    fw_version: int = FW_VERSION

    def __post_init__(self):
        self.vent_log: list[tuple[int, str]] = []     # (device ms, cause) of every vent while armed
        self.slew_limited = 0
        self.armed = False
        self.boot()

    def boot(self, now: int | None = None) -> None:
        """Power-on: vented, disarmed, new boot_id."""
        if self.armed and now is not None:
            self.vent_log.append((now, "device reset"))
        self.boot_id = self.rng.getrandbits(32)
        self.armed = False
        self.faults = 0
        self.conditions = 0              # persisting fault conditions (sensor invalid, ...)
        self.p_limit = (0,) * self.m
        self.slew = (0,) * self.m
        self.angle_min = (0,) * self.n
        self.angle_max = (0,) * self.n
        self.last_seq = 0
        self.last_cmd_seq = 0
        self.cmd = (0,) * self.m
        self.cmd_until = 0
        self.last_valid = 0
        self.pressure_raw = (0,) * self.m        # the last measured pressures (check)
        self.rx_errors: list[int] = []

    def hello(self) -> P.Hello:
        return P.Hello(self.boot_id, self.fw_version, self.n, self.m, self.period_ms, self.watchdog_ms,
                       tuple(self.p_ceiling))

    def vent(self, fault: int = 0, now: int | None = None) -> None:
        if self.armed and now is not None:
            if any(self.cmd) and self.cmd_until <= now:       # the ttl had already exhausted the muscles
                self.vent_log.append((self.cmd_until, "ttl"))
            self.vent_log.append((now, VENT_CAUSES.get(fault, f"device fault 0x{fault:04x}")))
        self.armed = False
        self.cmd = (0,) * self.m
        self.faults |= fault

    def applied(self, now: int) -> tuple[int, ...]:
        """Pressures (0.1 kPa) the valves hold now: the last CMD until its ttl, else vented."""
        if not self.armed or now >= self.cmd_until:
            return (0,) * self.m
        return self.cmd

    def handle(self, seq: int, msg: P.Message, now: int) -> list[P.Message]:
        """React to one valid frame from the host; return the replies."""
        if isinstance(msg, P.Arm):
            return [self._arm(seq, msg, now)]
        if isinstance(msg, P.Cmd):
            reply = self._cmd(seq, msg, now)
            return [reply] if reply else []
        if isinstance(msg, P.Vent):
            self.vent(P.F_VENT_REQUESTED, now)
            return [P.Ack(seq, P.VENT)]
        if isinstance(msg, P.Ping):
            if not self.armed:
                return [self.hello()]
            self.last_valid = now
            return [P.Ack(seq, P.PING)]
        return []

    def _arm(self, seq: int, msg: P.Arm, now: int) -> P.Message:
        if any(p > c for p, c in zip(msg.p_limit, self.p_ceiling)):
            return P.Nack(seq, P.ARM, P.R_ABOVE_CEILING)
        if self.conditions or any(p > lim + OVERPRESSURE_MARGIN_RAW
                                  for p, lim in zip(self.pressure_raw, msg.p_limit)):
            return P.Nack(seq, P.ARM, P.R_FAULT_LATCHED)
        if any(lo >= hi for lo, hi in zip(msg.angle_min, msg.angle_max)) or not all(msg.slew):
            return P.Nack(seq, P.ARM, P.R_OUT_OF_RANGE)
        self.armed, self.faults = True, 0
        self.p_limit, self.angle_min, self.angle_max = msg.p_limit, msg.angle_min, msg.angle_max
        self.slew = msg.slew
        self.last_seq, self.cmd, self.cmd_until, self.last_valid = seq, (0,) * self.m, 0, now
        return P.Ack(seq, P.ARM)

    def _cmd(self, seq: int, msg: P.Cmd, now: int) -> P.Message | None:
        if not self.armed:
            return P.Nack(seq, P.CMD, P.R_NOT_ARMED)
        if not P.seq_newer(seq, self.last_seq):
            return P.Nack(seq, P.CMD, P.R_STALE_SEQ)
        if not 0 < msg.ttl_ms <= 1000 or any(p > c for p, c in zip(msg.pressure, self.p_ceiling)):
            self.vent(P.F_CMD_RANGE, now)
            return P.Nack(seq, P.CMD, P.R_OUT_OF_RANGE)
        if not 0 <= P.age_ms(now, msg.ref_t_ms) <= msg.ttl_ms:
            return P.Nack(seq, P.CMD, P.R_STALE_SEQ)
        held = self.applied(now)
        want = tuple(min(p, lim) for p, lim in zip(msg.pressure, self.p_limit))
        self.cmd = tuple(max(h - s, min(h + s, w)) for h, s, w in zip(held, self.slew, want))
        self.slew_limited += self.cmd != want
        self.cmd_until, self.last_valid = msg.ref_t_ms + msg.ttl_ms, now
        self.last_seq = self.last_cmd_seq = seq
        return None

    def receive(self, decoder: P.FrameDecoder, data: bytes, now: int,
                on_frame: Callable[[P.Frame], None] | None = None) -> list[P.Message]:
        """Bytes from the host, frame by frame in the order they came: each dropped frame counts
        toward the bad-frame burst, each valid one is handled; return the replies."""
        replies: list[P.Message] = []
        pieces = data.split(b"\x00")
        for i, piece in enumerate(pieces):
            before = decoder.dropped
            frames = decoder.feed(piece if i == len(pieces) - 1 else piece + b"\x00")
            for _ in range(decoder.dropped - before):
                self.rx_error(now)
            for f in frames:
                if on_frame is not None:
                    on_frame(f)
                replies += self.handle(f.seq, f.msg, now)
        return replies

    def rx_error(self, now: int) -> None:
        self.rx_errors = [t for t in self.rx_errors if now - t < RX_ERROR_WINDOW_MS] + [now]
        if len(self.rx_errors) > RX_ERROR_LIMIT:
            self.vent(P.F_FRAME_ERRORS if self.armed else 0, now)

    def watchdog_due(self) -> int | None:
        """The device ms at which the watchdog fires if nothing valid comes (None while vented)."""
        return self.last_valid + self.watchdog_ms + 1 if self.armed else None

    def expire(self, now: int) -> None:
        """The watchdog, at 1 ms resolution: vent if no valid CMD or PING for more than `watchdog_ms`."""
        if self.armed and now - self.last_valid > self.watchdog_ms:
            self.vent(P.F_WATCHDOG, now)

    def check(self, now: int, angle_raw: tuple[int, ...], pressure_raw: tuple[int, ...]) -> None:
        """Per-sample supervision: watchdog, angle range, over-pressure, fault conditions."""
        self.pressure_raw = tuple(pressure_raw)
        self.expire(now)
        if self.conditions:
            self.vent(self.conditions, now)
        if not self.armed:
            return
        if any(not lo <= a <= hi for a, lo, hi in zip(angle_raw, self.angle_min, self.angle_max)):
            self.vent(P.F_ANGLE_RANGE, now)
        elif any(p > lim + OVERPRESSURE_MARGIN_RAW for p, lim in zip(pressure_raw, self.p_limit)):
            self.vent(P.F_OVERPRESSURE, now)

    def telem(self, now: int, angle_raw, pressure_raw) -> P.Telem:
        return P.Telem(now & P.U32_MAX, int(self.armed), self.faults & 0xFFFF, self.last_cmd_seq,
                       tuple(angle_raw), tuple(pressure_raw))


def _clip_i16(x: float) -> int:
    return int(max(P.I16_MIN, min(P.I16_MAX, round(x))))


def _clip_u16(x: float) -> int:
    return int(max(0, min(P.U16_MAX, round(x))))


class Emulator:
    """Firmware + plant on the master side of a pty; `path` is the device to give the host."""

    def __init__(self, plant: Plant, *, speed: float = 1.0, fault: str = "none",
                 fault_after_s: float = 2.0, stall_s: float = 1.0, seed: int | None = None,
                 p_ceiling_kpa: float = 400.0, watchdog_ms: int = 300, proto_version: int = P.VERSION,
                 fw_version: int = FW_VERSION, log: Callable[[str], None] | None = None):
        if fault not in FAULT_MODES:
            raise ValueError(f"fault {fault!r}: choose one of {', '.join(FAULT_MODES)}")
        if not speed > 0:
            raise ValueError(f"speed {speed!r} must be > 0")
        self.plant, self.speed, self.fault = plant, float(speed), fault
        self.fault_after_ms, self.stall_ms = int(fault_after_s * 1000), int(stall_s * 1000)
        self.rng = random.Random(seed)
        self.fw = Firmware(plant.n, plant.m, int(round(plant.period_s * 1000)), watchdog_ms,
                           (P.pressure_limit_to_wire(p_ceiling_kpa),) * plant.m, random.Random(seed),
                           fw_version=fw_version)
        self.proto_version = proto_version
        self.log = log or (lambda msg: None)
        self.decoder = P.FrameDecoder(P.Shape(plant.n, plant.m), accept=P.HOST_TO_DEVICE)
        self.received: list[tuple[int, int, P.Message]] = []   # (t_ms, seq, msg) of valid host frames
        self.replies: collections.deque = collections.deque(maxlen=10_000)   # the latest non-TELEM messages sent
        self.sent_count = 0
        self.tx_dropped = 0
        self.lock = threading.RLock()
        self._wlock = threading.Lock()
        self._seq = 0
        self._reading = True
        self._silent = False
        self._delay_s = 0.0                       # wall seconds each host frame is held back
        self._delay_once = False
        self._delayed: collections.deque = collections.deque()   # (due monotonic, bytes)
        self._sensor: dict = {}                   # injected sensor faults: stuck, offset, stale, leak
        self._stale: P.Telem | None = None        # the TELEM a "stale" sensor keeps repeating
        self._first_arm_ms: int | None = None
        self._fault_done = False
        self._stop = threading.Event()
        self._paused = threading.Event()          # set by the device loop while it does not read
        self._thread: threading.Thread | None = None
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)            # no echo, no line discipline before the host opens it
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self._tick_ms = 0                 # device time of the last tick
        self._tick_wall = time.monotonic()
        self.angle = (0,) * plant.n
        self.pressure = (0,) * plant.m
        self._send(self.fw.hello())       # boot message; nobody may be listening yet

    # ------------------------------------------------------------------ clock and I/O
    def now_ms(self) -> int:
        """Device clock (ms since boot). It advances one period per tick and at most one period
        between ticks, so if this process is starved of CPU the device's time slows down instead of
        jumping ahead - a real MCU is never descheduled, and a jump would fire its watchdog spuriously."""
        elapsed = (time.monotonic() - self._tick_wall) * self.speed * 1000.0
        return self._tick_ms + int(min(elapsed, self.fw.period_ms))

    def _send(self, msg: P.Message) -> None:
        if self._silent:
            return
        if not isinstance(msg, P.Telem):
            self.replies.append(msg)
        data = P.encode(msg, self._seq, P.Shape(self.fw.n, self.fw.m), self.proto_version)
        self._seq = (self._seq + 1) & 0xFFFF
        if self.fault == "bitflip" and self.rng.random() < 0.05:
            b = bytearray(data)
            i = self.rng.randrange(len(b) - 1)
            b[i] ^= 1 << self.rng.randrange(8)
            data = bytes(b)
        self.write_raw(data)
        self.sent_count += 1

    def write_raw(self, data: bytes) -> None:
        """Write bytes to the host; dropped (and counted) if the host is not reading (non-blocking TX)."""
        with self._wlock:
            try:
                os.write(self.master, data)
            except (BlockingIOError, OSError):
                self.tx_dropped += 1

    # ------------------------------------------------------------------ test hooks
    def send(self, msg: P.Message, seq: int | None = None) -> None:
        """Send one message now (tests: unsolicited HELLO, TELEM, ...)."""
        with self.lock:
            if seq is not None:
                self._seq = seq
            self._send(msg)

    def inject(self, conditions: int) -> None:
        """Set persisting fault conditions (e.g. P.F_ANGLE_SENSOR); 0 clears them."""
        with self.lock:
            self.fw.conditions = conditions

    def reboot(self) -> None:
        """An ESP32 reset: new boot_id, vented, disarmed, HELLO."""
        with self.lock:
            self.fw.boot(self.now_ms())
            self._send(self.fw.hello())
            self.log(f"emulator: reset, new boot_id 0x{self.fw.boot_id:08x}")

    def set_reading(self, on: bool) -> None:
        """Stop (False) or resume reading the host's bytes (the device stops draining). Stopping returns
        once the device loop has seen it, so no read already under way drains bytes written after."""
        self._paused.clear()
        self._reading = on
        if not on and self._thread is not None and self._thread.is_alive() \
                and self._thread is not threading.current_thread():
            self._paused.wait(1.0)

    def set_silent(self, on: bool) -> None:
        """Stop (True) or resume sending anything (a dead TX line)."""
        self._silent = on

    def delay_host_frames(self, device_ms: float, once: bool = False) -> None:
        """Hold every byte from the host back by `device_ms` before the firmware sees it (0: off), in
        order (a stalled USB stack); `once`: only the next read, which later frames then overtake."""
        self._delay_s = device_ms / 1000.0 / self.speed
        self._delay_once = once

    def sensor_fault(self, kind: str, value: float = 0.0) -> None:
        """Break a sensor from the next tick on: "stuck" (the angle reads what it reads now),
        "offset" (the angle reads `value` deg more: a jump), "stale" (TELEM repeats its last
        sample, t_ms included), "leak" (muscle 0 reads `value` kPa more: a valve leaking in),
        "none" clears them all."""
        if kind not in ("stuck", "offset", "stale", "leak", "none"):
            raise ValueError(f"sensor fault {kind!r}: choose stuck, offset, stale, leak or none")
        with self.lock:
            if kind == "none":
                self._sensor = {}
            elif kind == "stuck":
                self._sensor["stuck"] = self.angle
            else:
                self._sensor[kind] = float(value)

    def mark(self) -> tuple[int, float]:
        """(device ms, perf_counter) now: the moment a test injects a fault."""
        with self.lock:
            return self.now_ms(), time.perf_counter()

    def vents_after(self, t_ms: int) -> list[tuple[int, str]]:
        """Moments (device ms, cause) the muscles went to exhaust at or after device time `t_ms`."""
        with self.lock:
            return [(t, c) for t, c in self.fw.vent_log if t >= t_ms]

    def snapshot(self) -> dict:
        with self.lock:
            return dict(armed=self.fw.armed, faults=self.fw.faults, boot_id=self.fw.boot_id,
                        applied=self.fw.applied(self.now_ms()), rx=dict(self.decoder.counts),
                        t_ms=self.now_ms(), vent_log=list(self.fw.vent_log), slew_limited=self.fw.slew_limited)

    def cmd_pressures(self) -> list[tuple[int, ...]]:
        """Raw (0.1 kPa) pressures of every valid CMD the device received."""
        with self.lock:
            return [msg.pressure for _, _, msg in self.received if isinstance(msg, P.Cmd)]

    # ------------------------------------------------------------------ the device loop
    def start(self) -> "Emulator":
        self._thread = threading.Thread(target=self.run, name="emulator", daemon=True)
        self._thread.start()
        return self

    def run(self) -> None:
        """Device main loop: read frames as they come, tick the plant every period."""
        period_wall = self.fw.period_ms / 1000.0 / self.speed
        next_tick = time.monotonic() + period_wall
        while not self._stop.is_set():
            timeout = max(0.0, next_tick - time.monotonic())
            with self.lock:
                due = self.fw.watchdog_due()
                if due is not None and due <= self._tick_ms + self.fw.period_ms:
                    timeout = min(timeout, max(0.0, self._wall_of(due) + 1e-4 - time.monotonic()))
                    if due <= self.now_ms():
                        self._timers(due)
            if self._delayed:
                timeout = min(timeout, max(0.0, self._delayed[0][0] - time.monotonic()))
            if self._reading:
                try:
                    ready, _, _ = select.select([self.master], [], [], timeout)
                except (OSError, ValueError):
                    return
                if ready:
                    self._read()
            else:
                self._paused.set()
                time.sleep(timeout)
            while self._delayed and self._delayed[0][0] <= time.monotonic():
                self._handle_bytes(self._delayed.popleft()[1])
            if time.monotonic() >= next_tick:
                self._tick()
                next_tick += period_wall
                if time.monotonic() > next_tick + period_wall:   # overran badly: skip, don't burst
                    next_tick = time.monotonic() + period_wall

    def _read(self) -> None:
        try:
            data = os.read(self.master, 4096)
        except BlockingIOError:
            return
        except OSError:
            return
        if self._delay_s > 0:
            self._delayed.append((time.monotonic() + self._delay_s, data))
            if self._delay_once:
                self._delay_s = 0.0
            return
        self._handle_bytes(data)

    def _timers(self, now: int) -> None:
        """Fire the watchdog at its own ms if it fell due at or before `now` (call with the lock held)."""
        due = self.fw.watchdog_due()
        if due is not None and due <= now:
            self.fw.expire(due)

    def _wall_of(self, device_ms: int) -> float:
        """The monotonic time at which the device clock reaches `device_ms` (within the current period)."""
        return self._tick_wall + (device_ms - self._tick_ms) / 1000.0 / self.speed

    def _handle_bytes(self, data: bytes) -> None:
        with self.lock:
            now = self.now_ms()
            self._timers(now)
            for reply in self.fw.receive(self.decoder, data, now,
                                         lambda f: self.received.append((now, f.seq, f.msg))):
                self._send(reply)
            if self.fw.armed and self._first_arm_ms is None:
                self._first_arm_ms = now

    def _tick(self) -> None:
        with self.lock:
            self._tick_ms += self.fw.period_ms
            self._tick_wall = time.monotonic()
            now = self._tick_ms
            self._timers(now)
            self._scheduled_faults(now)
            applied = self.fw.applied(now)
            angle, pressure = self.plant.step(np.array(applied, dtype=np.float64) * P.PRESSURE_LSB_KPA)
            self.angle = tuple(_clip_i16(a / P.ANGLE_LSB_DEG) for a in angle)
            self.pressure = tuple(_clip_u16(p / P.PRESSURE_LSB_KPA) for p in pressure)
            angle, pressure = self._sensed()
            self.fw.check(now, angle, pressure)
            telem = self.fw.telem(now, angle, pressure)
            if "stale" in self._sensor:
                self._stale = self._stale or telem
                telem = self._stale
            else:
                self._stale = None
            self._send(telem)
            if self.fault == "garbage" and (now // 1000) != ((now - self.fw.period_ms) // 1000):
                junk = bytes(self.rng.randrange(1, 256) for _ in range(24))
                self.write_raw(b"ets Jun  8 2016 rst:0x1 " + junk + b"\x00" * 5)

    def _sensed(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """What the sensors report (raw), after injected sensor faults."""
        angle, pressure = self.angle, self.pressure
        if "stuck" in self._sensor:
            angle = self._sensor["stuck"]
        if "offset" in self._sensor:
            angle = tuple(_clip_i16(a + self._sensor["offset"] / P.ANGLE_LSB_DEG) for a in angle)
        if "leak" in self._sensor:
            pressure = (_clip_u16(pressure[0] + self._sensor["leak"] / P.PRESSURE_LSB_KPA),) + pressure[1:]
        return angle, pressure

    def _scheduled_faults(self, now: int) -> None:
        if self._first_arm_ms is None or self.fault in ("none", "bitflip", "garbage"):
            return
        since = now - self._first_arm_ms - self.fault_after_ms
        if since < 0:
            return
        if self.fault == "stall":
            self._reading = since >= self.stall_ms
        elif self.fault == "silent":
            self._silent = True
        elif self.fault == "reset" and not self._fault_done:
            self._fault_done = True
            self.fw.boot(now)
            self._send(self.fw.hello())

    # ------------------------------------------------------------------ shutdown
    def stop(self) -> None:
        """Stop the device loop (the pty stays open)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def vanish(self) -> None:
        """The device disappears: stop and close the master side (a USB unplug)."""
        self.stop()
        if self.master is not None:
            os.close(self.master)
            self.master = None

    def close(self) -> None:
        """Stop and close both ends of the pty; safe to call twice."""
        self.stop()
        for attr in ("master", "slave"):
            fd = getattr(self, attr)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, attr, None)

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


def make_plant(cfg_env, seed: int | None = None) -> Plant:
    """The project's simulator (`tracker_lite.envs.make_env`) as the emulator's plant."""
    return EnvPlant(make_env(cfg_env, 0 if seed is None else int(seed)), seed=seed)
