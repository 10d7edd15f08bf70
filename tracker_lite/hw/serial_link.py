"""The host end of the serial link: one port, one reader thread, writes under a lock.

`SerialLink` opens the rig's port with pyserial (`exclusive=True`, read and write timeouts),
runs one reader thread that owns `read()` and feeds a `protocol.FrameDecoder`, and queues
every decoded frame with its arrival time (`time.perf_counter`). Writes go through `send`,
which numbers frames (u16 seq per sender) and holds a lock. Anything the reader cannot
handle (a `SerialException`, an `OSError`, a bug in the decoder) ends the link through a
`Down` event in the queue, never by killing the process silently.

The link has no notion of arming: it never sends ARM on its own, so a reconnection
(`reconnect`) ends with a fresh HELLO and an operator's answer, not with motion.
"""
from __future__ import annotations

import collections
import errno
import os
import select
import threading
import time
from dataclasses import dataclass
from typing import Callable

import serial

from . import protocol as P

BAUD = 115200
READ_TIMEOUT_S = 0.02        # reader wakes at least this often to check for stop
WRITE_TIMEOUT_S = 0.05       # a write blocked longer than this means "device not reading"
HELLO_WAIT_S = 2.0           # docs/protocol.md 1: wait up to 2 s for HELLO after opening
PING_EVERY_S = 0.25          # re-ask for HELLO (emulators and already-booted rigs do not reset on open)
MIN_FW_VERSION = 2           # the first firmware that enforces ARM's slew limit and CMD's ref_t_ms


class LinkError(RuntimeError):
    """The serial link cannot be used; `reason` is a short machine-readable tag."""

    reason = "link"


class PortBusyError(LinkError):
    reason = "port_busy"


class PortNotFoundError(LinkError):
    reason = "port_not_found"


class PortPermissionError(LinkError):
    reason = "port_permission"


class NoHelloError(LinkError):
    reason = "no_hello"


class ProtocolMismatchError(LinkError):
    reason = "protocol_mismatch"


class LinkDownError(LinkError):
    reason = "link_down"


class WriteTimeoutError(LinkError):
    reason = "write_timeout"


@dataclass(frozen=True)
class Received:
    """A valid frame and the host time (perf_counter, s) at which its bytes were read."""
    t: float
    frame: P.Frame


@dataclass(frozen=True)
class Down:
    """The reader stopped: the port failed (unplug, pty closed) or the decoder raised."""
    t: float
    error: BaseException


def open_port(path: str, *, read_timeout: float = READ_TIMEOUT_S,
              write_timeout: float = WRITE_TIMEOUT_S) -> serial.Serial:
    """Open `path` exclusively at 115200 8N1 with timeouts; clear LinkError subclasses on failure."""
    port = serial.Serial(port=None, baudrate=BAUD, bytesize=8, parity="N", stopbits=1,
                         timeout=read_timeout, write_timeout=write_timeout,
                         xonxoff=False, rtscts=False, dsrdtr=False, exclusive=True)
    # Both lines asserted is "idle" on ESP32 auto-reset circuits; set before open (pyserial#729).
    port.dtr = True
    port.rts = True
    port.port = path
    try:
        port.open()
    except serial.SerialException as e:
        raise _open_error(path, e) from None
    return port


def _open_error(path: str, e: serial.SerialException) -> LinkError:
    text = str(e)
    if "exclusively lock" in text:
        return PortBusyError(
            f"port busy: {path} is already open in another program (a second tracker-lite, "
            f"screen, minicom?). Close that program, or find it with `fuser -v {path}`.")
    code = getattr(e, "errno", None)
    if code == errno.ENOENT or "No such file" in text:
        return PortNotFoundError(
            f"no serial device at {path}: is the rig plugged in? `tracker-lite ports` lists candidates.")
    if code == errno.EACCES or "Permission denied" in text:
        return PortPermissionError(
            f"permission denied on {path}: add yourself to the dialout group "
            f"(`sudo usermod -aG dialout $USER`, then log in again).")
    return LinkError(f"cannot open {path}: {text}")


class SerialLink:
    """docs/protocol.md over one pyserial port; use as a context manager or call close()."""

    def __init__(self, path: str, *, read_timeout: float = READ_TIMEOUT_S,
                 write_timeout: float = WRITE_TIMEOUT_S, keep_sent: int = 100_000,
                 log: Callable[[str], None] | None = None):
        self.path = path
        self._read_timeout = read_timeout
        self._write_timeout = write_timeout
        self.log = log or (lambda msg: None)
        self.decoder = P.FrameDecoder(None, accept=P.DEVICE_TO_HOST)
        self.hello: P.Hello | None = None
        self.sent: collections.deque = collections.deque(maxlen=keep_sent)  # (t, seq, msg)
        self.drop_times: collections.deque = collections.deque(maxlen=1024)
        self._events: collections.deque = collections.deque(maxlen=4096)
        self._cond = threading.Condition()
        self._write_lock = threading.Lock()
        self._seq = 0
        self._port: serial.Serial | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self.open()

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Open the port and start the reader thread (raises PortBusyError etc.)."""
        self._port = open_port(self.path, read_timeout=self._read_timeout, write_timeout=self._write_timeout)
        # Discard whatever came before (boot log, stale frames). Only here, before the reader
        # starts: a flush racing the reader's select/read makes pyserial (VMIN=0) report a
        # disconnect ("readiness to read but returned no data").
        self._port.reset_input_buffer()
        self.error = None
        self._stop.clear()
        with self._cond:
            self._events.clear()
        self._thread = threading.Thread(target=self._reader, name=f"serial-reader {self.path}", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the reader and close the port; safe to call twice."""
        self._stop.set()
        port, thread = self._port, self._thread
        if port is not None:
            try:
                port.cancel_read()
            except Exception:  # noqa: BLE001 - port may already be broken
                pass
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=2.0)
        if port is not None:
            try:
                port.close()
            except Exception:  # noqa: BLE001
                pass
        self._port, self._thread = None, None

    def __enter__(self) -> "SerialLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def alive(self) -> bool:
        return self._port is not None and self.error is None and self._thread is not None \
            and self._thread.is_alive()

    # ------------------------------------------------------------------ reader
    def _reader(self) -> None:
        port = self._port
        while not self._stop.is_set():
            try:
                data = port.read(port.in_waiting or 1)
            except Exception as e:  # noqa: BLE001 - SerialException, OSError, TypeError on a closed fd
                if not self._stop.is_set():
                    self._fail(e)
                return
            if not data:
                continue
            t = time.perf_counter()
            try:
                before = self.decoder.dropped
                frames = self.decoder.feed(data)
                for _ in range(self.decoder.dropped - before):
                    self.drop_times.append(t)
            except Exception as e:  # noqa: BLE001 - a decoder bug ends the link, loudly
                self._fail(RuntimeError(f"frame decoder failed: {e!r}"))
                return
            with self._cond:
                for f in frames:
                    self._events.append(Received(t, f))
                self._cond.notify_all()

    def _fail(self, e: BaseException) -> None:
        self.error = e
        with self._cond:
            self._events.append(Down(time.perf_counter(), e))
            self._cond.notify_all()

    # ------------------------------------------------------------------ receive
    def get(self, timeout: float) -> Received | Down | None:
        """Next event in arrival order, or None after `timeout` seconds."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._events:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._events.popleft()

    def pending(self) -> int:
        with self._cond:
            return len(self._events)

    def drops_within(self, window_s: float) -> int:
        """Frames dropped by the decoder in the last `window_s` seconds."""
        now = time.perf_counter()
        return sum(1 for t in self.drop_times if now - t <= window_s)

    # ------------------------------------------------------------------ send
    def send(self, msg: P.Message) -> tuple[int, float]:
        """Encode, number and write `msg`; return (seq, perf_counter after the write)."""
        port = self._port
        if port is None or self.error is not None:
            raise LinkDownError(f"link to {self.path} is down ({self.error!r})")
        with self._write_lock:
            seq = self._seq
            data = P.encode(msg, seq, self.decoder.shape or P.Shape())
            try:
                self._write(port, data)
            except serial.SerialTimeoutException:
                self.error = self.error or TimeoutError("write timeout")
                raise WriteTimeoutError(
                    f"write to {self.path} timed out after {self._write_timeout * 1000:.0f} ms: "
                    f"the device is not reading (stalled or hung firmware)") from None
            except (serial.SerialException, OSError) as e:
                self.error = self.error or e
                raise LinkDownError(f"write to {self.path} failed: {e}") from None
            self._seq = (seq + 1) & 0xFFFF
            t = time.perf_counter()
            self.sent.append((t, seq, msg))
        return seq, t

    def _write(self, port: serial.Serial, data: bytes) -> None:
        """Hand `data` to the OS, as pyserial's write does, waiting after each part for the port to take
        more; SerialTimeoutException if it has not within `write_timeout` (the device stopped reading).
        pyserial's own write also raises when the port could take more but the thread was not scheduled
        in time (pyserial#281): on a busy host that is host slowness, not a device that stopped reading,
        and it is measured elsewhere (latency, overruns)."""
        fd = getattr(port, "fd", None)
        if fd is None:                           # not a POSIX port (a pyserial URL): its own write
            port.write(data)
            return
        deadline = time.monotonic() + self._write_timeout
        view = memoryview(data)
        while True:
            try:
                view = view[os.write(fd, view):]
            except BlockingIOError:
                pass
            except InterruptedError:
                continue
            _, ready, _ = select.select([], [fd], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                raise serial.SerialTimeoutException("Write timeout")
            if not len(view):
                return

    # ------------------------------------------------------------------ handshake
    def handshake(self, timeout: float = HELLO_WAIT_S) -> P.Hello:
        """Discard queued frames, ask for and wait up to `timeout` s for a valid HELLO."""
        with self._cond:
            self._events.clear()
        deadline = time.monotonic() + timeout
        next_ping = time.monotonic() + 0.05
        while True:
            now = time.monotonic()
            if now >= deadline:
                raise NoHelloError(
                    f"no HELLO from {self.path} within {timeout:g} s: is this a tracker-lite rig "
                    f"(docs/protocol.md, version {P.VERSION})? Dropped frames: {self.decoder.dropped}.")
            if now >= next_ping:
                self.send(P.Ping())
                next_ping = now + PING_EVERY_S
            ev = self.get(min(deadline, next_ping) - now)
            if self.decoder.foreign_hello is not None:
                ver, hello = self.decoder.foreign_hello
                raise ProtocolMismatchError(
                    f"protocol mismatch: the device at {self.path} speaks protocol version {ver} "
                    f"(firmware {hello.fw_version}), this host speaks version {P.VERSION}; flash a firmware "
                    f"for protocol v{P.VERSION} (>= {MIN_FW_VERSION}) or use a matching tracker-lite. Not armed.")
            if isinstance(ev, Down):
                raise LinkDownError(f"{self.path} failed during the handshake: {ev.error}")
            if isinstance(ev, Received) and isinstance(ev.frame.msg, P.Hello):
                return self._accept_hello(ev.frame.msg)

    def _accept_hello(self, hello: P.Hello) -> P.Hello:
        if not (1 <= hello.n and 1 <= hello.m and 8 + 9 + 2 * (hello.n + hello.m) <= P.MAX_FRAME):
            raise LinkError(f"HELLO announces n={hello.n} joints, m={hello.m} muscles: not supported")
        if hello.period_ms == 0 or hello.watchdog_ms == 0:
            raise LinkError(f"HELLO announces period_ms={hello.period_ms}, watchdog_ms={hello.watchdog_ms}")
        if hello.fw_version < MIN_FW_VERSION:
            raise ProtocolMismatchError(
                f"protocol mismatch: the rig at {self.path} runs firmware {hello.fw_version}, this host needs "
                f">= {MIN_FW_VERSION} (slew limit in ARM, CMD age on the device clock); update the firmware. "
                f"Not armed.")
        self.hello = hello
        self.decoder.shape = P.Shape(hello.n, hello.m)
        self.log(f"rig at {self.path}: boot_id 0x{hello.boot_id:08x}, firmware {hello.fw_version}, "
                 f"{hello.n} joint(s), {hello.m} muscle(s), period {hello.period_ms} ms, "
                 f"watchdog {hello.watchdog_ms} ms")
        return hello

    def reconnect(self, confirm: Callable[[str], bool], *, retry_s: float = 1.0,
                  give_up_s: float | None = None) -> bool:
        """Reopen the port until a HELLO arrives, then ask the operator; never arms by itself."""
        self.close()
        self.log(f"link to {self.path} lost: waiting for the rig (check the cable, replug it)...")
        start = time.monotonic()
        while give_up_s is None or time.monotonic() - start < give_up_s:
            try:
                self.open()
                hello = self.handshake()
                return bool(confirm(f"rig back at {self.path} (boot_id 0x{hello.boot_id:08x}), "
                                    f"vented. Re-arm and continue?"))
            except (LinkError, serial.SerialException, OSError) as e:
                self.close()
                self.log(f"  not yet: {e}")
                time.sleep(retry_s)
        return False
