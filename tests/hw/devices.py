"""The two devices the device-rule tests run against: the Python emulator and the C firmware.

- `CFirmware`: the C core (firmware/core, built as firmware/build/libfwcore.so) behind the
  interface of `tracker_lite.hw.emulator.Firmware` (handle, check, expire, applied, ...), by ctypes.
- `CEmulator`: the C host build (firmware/build/fw_host: the core behind a pty with the same toy
  plant) behind the interface of `tracker_lite.hw.emulator.Emulator`, driven over its --control
  channel (firmware/host/fw_host.c says what each line does).
- `Emulator`, `Firmware`: factories that make whichever device `use_device` selected ("python" by
  default), so the fault-matrix rows run unchanged against either.

Test code only: the tracker_lite package never imports, loads or links the firmware.
`build()` runs `make -C firmware` once per process; without a C compiler the C cases skip, except
with CI=true, where they fail. FW_SANITIZE=1 runs the host build compiled with AddressSanitizer and
UBSan (firmware/build/fw_host_san): a memory or UB error aborts it, and its exit fails the test.
"""
from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import queue
import random
import shutil
import subprocess
import threading
import time
from pathlib import Path
from types import SimpleNamespace

from tracker_lite.hw import protocol as P
from tracker_lite.hw import emulator as py_emulator
from tracker_lite.hw.emulator import VENT_CAUSES, ToyPlant

FIRMWARE = Path(__file__).resolve().parents[2] / "firmware"
BUILD = FIRMWARE / "build"
DEVICES = ("python", "c")
# the fault-matrix rows about the device side, run against both devices
DEVICE_ROWS = ("L2", "L7", "L8", "L10", "L11", "F1", "F2", "F3", "F4", "F5", "F7")
EV_VENT, EV_TTL, EV_RESET = 1, 2, 3
RX_KINDS = ("none", "ok", "empty", "cobs", "oversize", "undersize", "crc", "version", "type", "length")

_build_lock = threading.Lock()
_built: Path | None = None


class FirmwareUnavailable(RuntimeError):
    """No C compiler or make on this machine."""


def build() -> Path:
    """Build the host build and the core library (once per process); the build folder."""
    global _built
    with _build_lock:
        if _built is not None:
            return _built
        missing = [tool for tool in ("make", os.environ.get("CC", "gcc")) if shutil.which(tool) is None]
        if missing:
            raise FirmwareUnavailable(f"cannot build firmware/: {', '.join(missing)} not found")
        res = subprocess.run(["make", "-C", str(FIRMWARE), "build/fw_host", "build/libfwcore.so"]
                             + (["build/fw_host_san"] if _sanitize() else []), capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"make -C firmware failed:\n{res.stdout}\n{res.stderr}")
        _built = BUILD
        return BUILD


def _sanitize() -> bool:
    return os.environ.get("FW_SANITIZE", "") not in ("", "0")


def require_firmware() -> Path:
    """build(), or skip the calling test without a compiler (fail instead when CI=true)."""
    import pytest
    try:
        return build()
    except FirmwareUnavailable as e:
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"{e}: CI must build and test the firmware")
        pytest.skip(str(e))


def _cause(kind: int, faults: int) -> str:
    if kind == EV_TTL:
        return "ttl"
    if kind == EV_RESET:
        return "device reset"
    return VENT_CAUSES.get(faults, f"device fault 0x{faults:04x}")


# ----------------------------------------------------------------------------- the core by ctypes

class _Event(ctypes.Structure):
    _fields_ = [("t_ms", ctypes.c_uint32), ("faults", ctypes.c_uint16), ("kind", ctypes.c_uint8)]


_lib_handle = None


def _lib():
    global _lib_handle
    if _lib_handle is None:
        lib = ctypes.CDLL(str(build() / "libfwcore.so"))
        vp, u32, sz = ctypes.c_void_p, ctypes.c_uint32, ctypes.c_size_t
        lib.fwp_sizeof.restype = sz
        lib.fwp_init.argtypes = [vp] + [ctypes.c_uint] * 6 + [ctypes.POINTER(ctypes.c_uint16), u32]
        lib.fw_step.restype = sz
        lib.fw_step.argtypes = [vp, u32, ctypes.c_char_p, sz, ctypes.c_char_p, sz]
        lib.fw_valves_at.argtypes = [vp, u32, ctypes.POINTER(ctypes.c_uint16)]
        lib.fw_watchdog_due.argtypes = [vp, ctypes.POINTER(u32)]
        lib.fw_pop_event.argtypes = [vp, ctypes.POINTER(_Event)]
        lib.fwp_sample.argtypes = [vp, ctypes.POINTER(ctypes.c_int16), ctypes.POINTER(ctypes.c_uint16),
                                   ctypes.c_int, ctypes.c_int]
        lib.fwp_info.argtypes = [vp, ctypes.POINTER(u32)]
        _lib_handle = lib
    return _lib_handle


class CFirmware:
    """The C core with the interface of `emulator.Firmware`: frames and a clock in, messages out."""

    def __init__(self, n: int = 1, m: int = 2, period_ms: int = 100, watchdog_ms: int = 300,
                 p_ceiling: tuple[int, ...] = (4000, 4000), rng: random.Random | None = None,
                 fw_version: int = py_emulator.FW_VERSION):
        self._c = _lib()
        self.n, self.m, self.period_ms, self.watchdog_ms = n, m, period_ms, watchdog_ms
        self.p_ceiling = tuple(p_ceiling)
        self.shape = P.Shape(n, m)
        self._fw = ctypes.create_string_buffer(self._c.fwp_sizeof())
        boot_id = (rng or random.Random()).getrandbits(32)
        ceil = (ctypes.c_uint16 * m)(*p_ceiling)
        if self._c.fwp_init(self._fw, n, m, period_ms, watchdog_ms, fw_version, P.VERSION, ceil, boot_id) != 0:
            raise ValueError(f"the core refused the configuration n={n} m={m}")
        self.vent_log: list[tuple[int, str]] = []
        self.conditions = 0                   # sensor faults given with the next sample (check)
        self.sent: list[P.Message] = []       # everything the core sent, TELEM included
        self._decoder = P.FrameDecoder(self.shape, accept=P.DEVICE_TO_HOST)
        self._tx = ctypes.create_string_buffer(16384)
        self._step(0)                         # the boot HELLO

    def _step(self, now: int, rx: bytes = b"") -> list[P.Message]:
        n = self._c.fw_step(self._fw, now & P.U32_MAX, rx, len(rx), self._tx, len(self._tx))
        msgs = [f.msg for f in self._decoder.feed(self._tx.raw[:n])]
        self.sent += msgs
        ev = _Event()
        while self._c.fw_pop_event(self._fw, ctypes.byref(ev)):
            self.vent_log.append((ev.t_ms, _cause(ev.kind, ev.faults)))
        return msgs

    def _info(self) -> list[int]:
        out = (ctypes.c_uint32 * 32)()
        self._c.fwp_info(self._fw, out)
        return list(out)

    armed = property(lambda self: bool(self._info()[0]))
    faults = property(lambda self: self._info()[1])
    boot_id = property(lambda self: self._info()[2])
    last_cmd_seq = property(lambda self: self._info()[3])
    slew_limited = property(lambda self: self._info()[4])

    @property
    def rx_counts(self) -> dict[str, int]:
        """The core's frame counts by the host codec's names (`ok` is every valid host frame)."""
        info = self._info()
        return {k: info[7 + i] for i, k in enumerate(RX_KINDS) if k != "none"}

    def handle(self, seq: int, msg: P.Message, now: int) -> list[P.Message]:
        return [m for m in self._step(now, P.encode(msg, seq, self.shape)) if not isinstance(m, P.Telem)]

    def feed(self, data: bytes, now: int) -> list[P.Message]:
        """Raw bytes from the host; the replies (no TELEM)."""
        return [m for m in self._step(now, data) if not isinstance(m, P.Telem)]

    def check(self, now: int, angle_raw, pressure_raw) -> None:
        a = (ctypes.c_int16 * self.n)(*angle_raw)
        p = (ctypes.c_uint16 * self.m)(*pressure_raw)
        self._c.fwp_sample(self._fw, a, p, int(not self.conditions & P.F_ANGLE_SENSOR),
                           int(not self.conditions & P.F_PRESSURE_SENSOR))
        self._step(now)

    def expire(self, now: int) -> None:
        self._step(now)

    def watchdog_due(self) -> int | None:
        due = ctypes.c_uint32()
        return due.value if self._c.fw_watchdog_due(self._fw, ctypes.byref(due)) else None

    def applied(self, now: int) -> tuple[int, ...]:
        out = (ctypes.c_uint16 * self.m)()
        self._c.fw_valves_at(self._fw, now & P.U32_MAX, out)
        return tuple(out)

    def rx_error(self, now: int) -> None:
        self._step(now, b"\x02\x01\x00")              # a 1-byte frame: dropped as undersize

    def telem(self, now: int, angle_raw, pressure_raw) -> P.Telem:
        return P.Telem(now & P.U32_MAX, int(self.armed), self.faults, self.last_cmd_seq,
                       tuple(angle_raw), tuple(pressure_raw))


# ----------------------------------------------------------------------------- the host build

class CEmulator:
    """The C host build on a pty, with the test hooks of `emulator.Emulator` it supports."""

    def __init__(self, plant=None, *, speed: float = 1.0, fault: str = "none", seed: int | None = None,
                 p_ceiling_kpa: float = 400.0, watchdog_ms: int = 300, proto_version: int = P.VERSION,
                 fw_version: int = py_emulator.FW_VERSION, log=None, **unsupported):
        if unsupported:
            raise ValueError(f"the C host build has no options {sorted(unsupported)}")
        if plant is not None and not (type(plant) is ToyPlant and plant.period_s == 0.1
                                      and abs(plant.a - 0.25) < 1e-12):
            raise ValueError("the C host build has its own plant: the default ToyPlant")
        if fault != "none":
            raise ValueError(f"the C host build injects no fault mode {fault!r}")
        exe = build() / ("fw_host_san" if _sanitize() else "fw_host")
        self.fw = SimpleNamespace(n=1, m=2, period_ms=100, watchdog_ms=int(watchdog_ms))
        self.shape = P.Shape(1, 2)
        self.log = log or (lambda msg: None)
        self._proc = subprocess.Popen(
            [str(exe), "--control", "--speed", repr(float(speed)), "--seed", str(0 if seed is None else seed),
             "--watchdog-ms", str(int(watchdog_ms)), "--p-ceiling-kpa", repr(float(p_ceiling_kpa)),
             "--fw-version", str(fw_version), "--proto-version", str(proto_version)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
        first = self._proc.stdout.readline().split()
        if len(first) != 2 or first[0] != "PTY":
            self._proc.kill()
            self._proc.wait()
            raise RuntimeError(f"fw_host did not start: {first}")
        self.path = first[1]
        self.master: object | None = self._proc
        self._received: list[tuple[int, int, P.Message]] = []
        self.replies: collections.deque = collections.deque(maxlen=10_000)
        self._vent_log: list[tuple[int, str]] = []
        self._rx_decoder = P.FrameDecoder(self.shape, accept=P.HOST_TO_DEVICE)
        self._tx_decoder = P.FrameDecoder(self.shape, accept=P.DEVICE_TO_HOST)
        self._answers: queue.Queue = queue.Queue()
        self._ask_lock = threading.Lock()
        self._lock = threading.Lock()
        self._tx_seq = 0x8000
        self._reported = False
        self._reader = threading.Thread(target=self._read_events, name="fw_host-events", daemon=True)
        self._reader.start()

    # --------------------------------------------------------------- the control channel
    def _read_events(self) -> None:
        for line in self._proc.stdout:
            kind, _, rest = line.strip().partition(" ")
            with self._lock:
                if kind == "RX":
                    t, frame = rest.split()
                    for f in self._rx_decoder.feed(P.cobs_encode(bytes.fromhex(frame)) + b"\x00"):
                        self._received.append((int(t), f.seq, f.msg))
                elif kind == "TX":
                    for f in self._tx_decoder.feed(bytes.fromhex(rest)):
                        self.replies.append(f.msg)
                elif kind == "EV":
                    t, ev, faults = (int(x) for x in rest.split())
                    self._vent_log.append((t, _cause(ev, faults)))
                else:
                    self._answers.put(line.strip())

    def _ask(self, command: str) -> str:
        with self._ask_lock:
            if self._proc.poll() is not None:
                raise RuntimeError(f"fw_host exited ({self._proc.returncode})")
            self._proc.stdin.write(command + "\n")
            self._proc.stdin.flush()
            try:
                answer = self._answers.get(timeout=5.0)
            except queue.Empty:
                raise RuntimeError(f"fw_host did not answer {command!r}") from None
        if answer.startswith("ERR"):
            raise ValueError(f"fw_host refused {command!r}")
        return answer

    # --------------------------------------------------------------- Emulator's interface
    def start(self) -> "CEmulator":
        return self

    def now_ms(self) -> int:
        return int(self._ask("now").split()[1])

    def mark(self) -> tuple[int, float]:
        return self.now_ms(), time.perf_counter()

    @property
    def received(self) -> list[tuple[int, int, P.Message]]:
        """(t_ms, seq, msg) of every valid host frame, up to now (synchronised with the device)."""
        self.now_ms()
        with self._lock:
            return list(self._received)

    def vents_after(self, t_ms: int) -> list[tuple[int, str]]:
        self.now_ms()                                 # every event logged before now has been read
        with self._lock:
            return [(t, c) for t, c in self._vent_log if t >= t_ms]

    def snapshot(self) -> dict:
        v = [int(x) for x in self._ask("snap").split()[1:]]
        rx = dict(zip(("ok", "empty", "cobs", "oversize", "undersize", "crc", "version", "type", "length"), v[8:]))
        rx["before_hello"] = 0
        with self._lock:
            log = list(self._vent_log)
        return dict(armed=bool(v[0]), faults=v[1], boot_id=v[2], applied=(v[3], v[4]), rx=rx, t_ms=v[5],
                    vent_log=log, slew_limited=v[6])

    def cmd_pressures(self) -> list[tuple[int, ...]]:
        return [msg.pressure for _, _, msg in self.received if isinstance(msg, P.Cmd)]

    def inject(self, conditions: int) -> None:
        self._ask(f"inject {int(conditions)}")

    def sensor_fault(self, kind: str, value: float = 0.0) -> None:
        if kind not in ("stuck", "offset", "stale", "leak", "none"):
            raise ValueError(f"sensor fault {kind!r}: choose stuck, offset, stale, leak or none")
        self._ask(f"sensor {kind} {float(value)!r}")

    def reboot(self) -> None:
        self._ask("reboot")

    def set_reading(self, on: bool) -> None:
        self._ask(f"reading {int(bool(on))}")

    def set_silent(self, on: bool) -> None:
        self._ask(f"silent {int(bool(on))}")

    def delay_host_frames(self, device_ms: float, once: bool = False) -> None:
        self._ask(f"delay {float(device_ms)!r} {int(bool(once))}")

    def write_raw(self, data: bytes) -> None:
        for i in range(0, len(data), 256):
            self._ask("raw " + data[i:i + 256].hex())

    def send(self, msg: P.Message, seq: int | None = None) -> None:
        if seq is not None:
            self._tx_seq = seq
        self.write_raw(P.encode(msg, self._tx_seq, self.shape))
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF

    def vanish(self) -> None:
        self._ask("vanish")
        self.master = None

    def stop(self) -> None:
        self.close()

    def close(self) -> None:
        """End the host build (it closes both ends of its pty); safe to call twice."""
        if self._proc.poll() is None:
            try:
                self._proc.stdin.write("quit\n")
                self._proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                pass
            try:
                self._proc.wait(timeout=3.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        for f in (self._proc.stdin, self._proc.stdout):
            with contextlib.suppress(OSError, ValueError):
                f.close()
        if self._reader is not threading.current_thread():
            self._reader.join(timeout=2.0)
        self.master = None
        if self._proc.returncode not in (0, -9) and not self._reported:   # 0: quit; -9: killed after a hang
            self._reported = True
            raise RuntimeError(f"fw_host ended with status {self._proc.returncode} (a sanitizer report or a "
                               "crash: see its stderr)")

    def __enter__(self) -> "CEmulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- selection

_current = ["python"]


def current() -> str:
    return _current[0]


@contextlib.contextmanager
def use_device(kind: str):
    """Make `Emulator` and `Firmware` build `kind` ("python" or "c") inside the block."""
    if kind not in DEVICES:
        raise ValueError(f"device {kind!r}: choose one of {DEVICES}")
    if kind == "c":
        require_firmware()
    before = current()
    _current[0] = kind
    try:
        yield
    finally:
        _current[0] = before


def Emulator(plant=None, **kw):  # noqa: N802 - stands in for the class
    """An emulated rig of the selected device."""
    if current() == "c":
        return CEmulator(plant, **kw)
    return py_emulator.Emulator(plant if plant is not None else ToyPlant(), **kw)


def Firmware(*args, **kw):  # noqa: N802
    """The device rules without a pty, of the selected device."""
    return CFirmware(*args, **kw) if current() == "c" else py_emulator.Firmware(*args, **kw)
