"""docs/protocol.md version 2 as a pure codec: bytes in, frames out; messages in wire units.

No I/O and no threads here. Messages hold the exact fixed-point integers that travel on
the wire (angle 0.01 deg as i16, pressure 0.1 kPa as u16, time ms as u32); the `*_to_wire`
and `*_from_wire` helpers convert to and from the units the agent uses. A `FrameDecoder`
turns an arbitrary byte stream into messages and counts every dropped frame by reason;
it never raises on bad input.

Frame (decoded, little-endian, 8..64 bytes): ver u8 | type u8 | seq u16 | payload | crc32 u32,
crc32 = zlib.crc32(ver .. payload). On the wire: COBS(frame) + b"\\x00".

Version 2 adds two fields to version 1 (docs/protocol.md, section 3): ARM carries a slew
limit per muscle (the most a muscle's set-point may change from one CMD to the next), and CMD
carries `ref_t_ms`, the device time of the TELEM it answers, so the device judges a set-point's
age on its own clock instead of from its arrival. HELLO keeps its version-1 layout, so a host
can read a HELLO of any version and say "protocol mismatch" instead of just dropping it.
"""
from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from typing import Iterable, Union

VERSION = 2
MAX_FRAME = 64          # decoded bytes, header + payload + crc
MIN_FRAME = 8           # header (4) + crc (4)
MAX_ENCODED = MAX_FRAME + 2   # COBS adds 1 byte per 254, plus slack; longer -> oversize

# Message types.
HELLO, TELEM, ACK, NACK = 0x01, 0x02, 0x03, 0x04
ARM, CMD, VENT, PING = 0x10, 0x11, 0x12, 0x13
TYPE_NAMES = {HELLO: "HELLO", TELEM: "TELEM", ACK: "ACK", NACK: "NACK",
              ARM: "ARM", CMD: "CMD", VENT: "VENT", PING: "PING"}

# TELEM `faults` bits.
F_WATCHDOG, F_OVERPRESSURE, F_ANGLE_RANGE, F_ANGLE_SENSOR = 0x0001, 0x0002, 0x0004, 0x0008
F_PRESSURE_SENSOR, F_VENT_REQUESTED, F_CMD_RANGE, F_FRAME_ERRORS = 0x0010, 0x0020, 0x0040, 0x0080
FAULT_NAMES = {
    F_WATCHDOG: "watchdog expired (no valid CMD/PING in time)",
    F_OVERPRESSURE: "over-pressure",
    F_ANGLE_RANGE: "angle out of the armed range",
    F_ANGLE_SENSOR: "angle sensor invalid",
    F_PRESSURE_SENSOR: "pressure sensor invalid",
    F_VENT_REQUESTED: "vent requested by host",
    F_CMD_RANGE: "command rejected as out of range",
    F_FRAME_ERRORS: "frame errors over threshold",
}

# NACK reasons.
R_NOT_ARMED, R_STALE_SEQ, R_OUT_OF_RANGE, R_FAULT_LATCHED, R_ABOVE_CEILING = 1, 2, 3, 4, 5
NACK_NAMES = {
    R_NOT_ARMED: "not armed",
    R_STALE_SEQ: "stale or duplicate seq",
    R_OUT_OF_RANGE: "value out of range",
    R_FAULT_LATCHED: "fault latched",
    R_ABOVE_CEILING: "limits above the device ceiling",
}

# Drop-counter names, one per rule of docs/protocol.md section 2. Not errors, counted apart:
# `empty` (a run of 0x00 delimiters) and `before_hello` (TELEM/ARM/CMD whose length needs
# the n, m of a HELLO not yet received; the host discards what comes before HELLO anyway).
DROP_REASONS = ("cobs", "oversize", "undersize", "crc", "version", "type", "length")


def describe_faults(bits: int) -> str:
    """Human-readable list of the fault bits set in `bits`."""
    names = [name for bit, name in FAULT_NAMES.items() if bits & bit]
    unknown = bits & ~sum(FAULT_NAMES)
    if unknown:
        names.append(f"unknown bits 0x{unknown:04x}")
    return ", ".join(names) if names else "none"


# ----------------------------------------------------------------------------- units

ANGLE_LSB_DEG = 0.01
PRESSURE_LSB_KPA = 0.1
I16_MIN, I16_MAX, U16_MAX, U32_MAX = -32768, 32767, 65535, 0xFFFFFFFF


def angle_from_wire(raw: int) -> float:
    return raw * ANGLE_LSB_DEG


def pressure_from_wire(raw: int) -> float:
    return raw * PRESSURE_LSB_KPA


def angle_to_wire(deg: float) -> int:
    """Degrees -> i16 in 0.01 deg (rounded); ValueError if not finite or out of i16 range."""
    if not math.isfinite(deg):
        raise ValueError(f"angle {deg!r} deg is not finite")
    raw = int(round(deg / ANGLE_LSB_DEG))
    if not I16_MIN <= raw <= I16_MAX:
        raise ValueError(f"angle {deg} deg does not fit the wire range +-327.67 deg")
    return raw


def pressure_limit_to_wire(kpa: float) -> int:
    """A pressure *limit* in kPa -> u16 in 0.1 kPa, rounded down so it never exceeds `kpa`."""
    if not math.isfinite(kpa) or kpa < 0:
        raise ValueError(f"pressure limit {kpa!r} kPa must be finite and >= 0")
    return int(min(U16_MAX, math.floor(min(kpa, 1e6) / PRESSURE_LSB_KPA + 1e-9)))


def pressure_cmd_to_wire(kpa: float, limit_raw: int) -> int:
    """A commanded pressure -> u16 in 0.1 kPa, clamped to [0, limit_raw]; non-finite -> 0 (vent)."""
    if not math.isfinite(kpa) or kpa <= 0:
        return 0
    raw = kpa / PRESSURE_LSB_KPA + 1e-9
    if not raw < limit_raw:                 # also catches overflow to inf for huge kpa
        return int(limit_raw)
    return max(0, int(math.floor(raw)))


def slew_to_wire(kpa_per_period: float) -> int:
    """A slew limit in kPa per period -> u16 in 0.1 kPa, rounded down (never looser), at least 1."""
    if not math.isfinite(kpa_per_period) or kpa_per_period <= 0:
        raise ValueError(f"slew limit {kpa_per_period!r} kPa per period must be finite and > 0")
    return int(max(1, min(U16_MAX, math.floor(min(kpa_per_period, 1e6) / PRESSURE_LSB_KPA + 1e-9))))


def age_ms(now: int, ref: int) -> int:
    """Device ms from u32 `ref` to u32 `now`; negative if `ref` lies ahead of `now` (modulo 2**32)."""
    d = (now - ref) & U32_MAX
    return d - (1 << 32) if d >= 1 << 31 else d


def seq_newer(seq: int, last: int) -> bool:
    """True if u16 `seq` is newer than `last` (modulo 2**16, window of 32768)."""
    return 0 < ((seq - last) & 0xFFFF) <= 32768


# ----------------------------------------------------------------------------- COBS

class CobsError(ValueError):
    """The bytes between two 0x00 delimiters are not valid COBS."""


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode `data` (no 0x00 in the result; the caller appends the delimiter)."""
    out = bytearray()
    code_idx, code = 0, 1
    out.append(0)
    for byte in data:
        if byte == 0:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
            continue
        out.append(byte)
        code += 1
        if code == 0xFF:
            out[code_idx] = code
            code_idx, code = len(out), 1
            out.append(0)
    out[code_idx] = code
    return bytes(out)


def cobs_decode(enc: bytes) -> bytes:
    """Decode one COBS block (without its 0x00 delimiter); CobsError if malformed."""
    out = bytearray()
    i, n = 0, len(enc)
    while i < n:
        code = enc[i]
        if code == 0:
            raise CobsError("0x00 inside a COBS block")
        i += 1
        end = i + code - 1
        if end > n:
            raise CobsError("COBS code runs past the end of the block")
        block = enc[i:end]
        if 0 in block:
            raise CobsError("0x00 inside a COBS block")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


# ----------------------------------------------------------------------------- messages

@dataclass(frozen=True)
class Hello:
    boot_id: int
    fw_version: int
    n: int
    m: int
    period_ms: int
    watchdog_ms: int
    p_ceiling: tuple[int, ...]      # (m,) 0.1 kPa


@dataclass(frozen=True)
class Telem:
    t_ms: int
    state: int                      # 0 vented, 1 armed
    faults: int
    last_cmd_seq: int
    angle: tuple[int, ...]          # (n,) 0.01 deg
    pressure: tuple[int, ...]       # (m,) 0.1 kPa


@dataclass(frozen=True)
class Ack:
    ack_seq: int
    ack_type: int


@dataclass(frozen=True)
class Nack:
    ack_seq: int
    ack_type: int
    reason: int


@dataclass(frozen=True)
class Arm:
    p_limit: tuple[int, ...]        # (m,) 0.1 kPa
    angle_min: tuple[int, ...]      # (n,) 0.01 deg
    angle_max: tuple[int, ...]      # (n,) 0.01 deg
    slew: tuple[int, ...]           # (m,) 0.1 kPa: largest change of a set-point between consecutive CMDs


@dataclass(frozen=True)
class Cmd:
    ttl_ms: int
    ref_t_ms: int                   # device t_ms of the TELEM this CMD answers; the ttl counts from it
    pressure: tuple[int, ...]       # (m,) 0.1 kPa


@dataclass(frozen=True)
class Vent:
    pass


@dataclass(frozen=True)
class Ping:
    pass


Message = Union[Hello, Telem, Ack, Nack, Arm, Cmd, Vent, Ping]
MSG_TYPE = {Hello: HELLO, Telem: TELEM, Ack: ACK, Nack: NACK, Arm: ARM, Cmd: CMD, Vent: VENT, Ping: PING}


@dataclass(frozen=True)
class Shape:
    """Numbers of joints `n` and muscles `m`, as announced in HELLO."""
    n: int = 1
    m: int = 2


def _pack_payload(msg: Message, shape: Shape) -> bytes:
    if isinstance(msg, Hello):
        if len(msg.p_ceiling) != msg.m:
            raise ValueError(f"HELLO p_ceiling has {len(msg.p_ceiling)} values for m={msg.m}")
        return struct.pack(f"<IHBBHH{msg.m}H", msg.boot_id, msg.fw_version, msg.n, msg.m,
                           msg.period_ms, msg.watchdog_ms, *msg.p_ceiling)
    if isinstance(msg, Telem):
        _check_len("TELEM angle", msg.angle, shape.n)
        _check_len("TELEM pressure", msg.pressure, shape.m)
        return struct.pack(f"<IBHH{shape.n}h{shape.m}H", msg.t_ms, msg.state, msg.faults,
                           msg.last_cmd_seq, *msg.angle, *msg.pressure)
    if isinstance(msg, Ack):
        return struct.pack("<HB", msg.ack_seq, msg.ack_type)
    if isinstance(msg, Nack):
        return struct.pack("<HBB", msg.ack_seq, msg.ack_type, msg.reason)
    if isinstance(msg, Arm):
        _check_len("ARM p_limit", msg.p_limit, shape.m)
        _check_len("ARM angle_min", msg.angle_min, shape.n)
        _check_len("ARM angle_max", msg.angle_max, shape.n)
        _check_len("ARM slew", msg.slew, shape.m)
        return struct.pack(f"<{shape.m}H{shape.n}h{shape.n}h{shape.m}H", *msg.p_limit, *msg.angle_min,
                           *msg.angle_max, *msg.slew)
    if isinstance(msg, Cmd):
        _check_len("CMD pressure", msg.pressure, shape.m)
        return struct.pack(f"<HI{shape.m}H", msg.ttl_ms, msg.ref_t_ms, *msg.pressure)
    if isinstance(msg, (Vent, Ping)):
        return b""
    raise TypeError(f"not a protocol message: {msg!r}")


def _check_len(what: str, values: tuple, want: int) -> None:
    if len(values) != want:
        raise ValueError(f"{what} has {len(values)} values, expected {want}")


def payload_len(mtype: int, shape: Shape | None, payload: bytes) -> int | None:
    """Expected payload length of `mtype`; None if it needs a shape that is not known yet."""
    if mtype == HELLO:
        return 12 + 2 * payload[7] if len(payload) >= 12 else 12
    if mtype in (ACK,):
        return 3
    if mtype == NACK:
        return 4
    if mtype in (VENT, PING):
        return 0
    if shape is None:
        return None
    if mtype == TELEM:
        return 9 + 2 * shape.n + 2 * shape.m
    if mtype == ARM:
        return 4 * shape.m + 4 * shape.n
    if mtype == CMD:
        return 6 + 2 * shape.m
    raise KeyError(mtype)


def _unpack_payload(mtype: int, payload: bytes, shape: Shape | None) -> Message:
    if mtype == HELLO:
        boot_id, fw, n, m, period, wd = struct.unpack_from("<IHBBHH", payload)
        return Hello(boot_id, fw, n, m, period, wd, struct.unpack_from(f"<{m}H", payload, 12))
    if mtype == ACK:
        return Ack(*struct.unpack("<HB", payload))
    if mtype == NACK:
        return Nack(*struct.unpack("<HBB", payload))
    if mtype == VENT:
        return Vent()
    if mtype == PING:
        return Ping()
    n, m = shape.n, shape.m
    if mtype == TELEM:
        v = struct.unpack(f"<IBHH{n}h{m}H", payload)
        return Telem(v[0], v[1], v[2], v[3], tuple(v[4:4 + n]), tuple(v[4 + n:]))
    if mtype == ARM:
        v = struct.unpack(f"<{m}H{n}h{n}h{m}H", payload)
        return Arm(tuple(v[:m]), tuple(v[m:m + n]), tuple(v[m + n:m + 2 * n]), tuple(v[m + 2 * n:]))
    if mtype == CMD:
        v = struct.unpack(f"<HI{m}H", payload)
        return Cmd(v[0], v[1], tuple(v[2:]))
    raise KeyError(mtype)


def encode_frame(mtype: int, seq: int, payload: bytes, ver: int = VERSION) -> bytes:
    """Raw frame (header + payload + crc), COBS-encoded and delimited; no validation of `mtype`."""
    body = struct.pack("<BBH", ver, mtype, seq & 0xFFFF) + payload
    frame = body + struct.pack("<I", zlib.crc32(body) & 0xFFFFFFFF)
    return cobs_encode(frame) + b"\x00"


def encode(msg: Message, seq: int, shape: Shape | None = None, ver: int = VERSION) -> bytes:
    """One message as wire bytes; ValueError/struct.error if a field does not fit its type."""
    shape = shape or Shape()
    try:
        payload = _pack_payload(msg, shape)
    except struct.error as e:
        raise ValueError(f"{type(msg).__name__}: a field does not fit its wire type ({e})") from None
    if 8 + len(payload) > MAX_FRAME:
        raise ValueError(f"{type(msg).__name__} frame would be {8 + len(payload)} bytes (> {MAX_FRAME})")
    return encode_frame(MSG_TYPE[type(msg)], seq, payload, ver)


@dataclass(frozen=True)
class Frame:
    seq: int
    msg: Message


class FrameDecoder:
    """Stream decoder: `feed(bytes) -> [Frame]`; every dropped frame is counted, nothing raises."""

    def __init__(self, shape: Shape | None = None, accept: Iterable[int] | None = None):
        self.shape = shape
        self.accept = set(accept) if accept is not None else set(TYPE_NAMES)
        self.counts = {reason: 0 for reason in DROP_REASONS}
        self.counts.update(ok=0, empty=0, before_hello=0)
        self.foreign_hello: tuple[int, Hello] | None = None   # (ver, HELLO) of a CRC-valid HELLO of another version
        self._buf = bytearray()
        self._overflow = False

    @property
    def dropped(self) -> int:
        """Total frames dropped by any rule of docs/protocol.md section 2."""
        return sum(self.counts[r] for r in DROP_REASONS)

    def feed(self, data: bytes) -> list[Frame]:
        """Consume bytes; return the valid frames completed by them, in order."""
        out: list[Frame] = []
        start = 0
        while True:
            idx = data.find(b"\x00", start)
            if idx < 0:
                self._append(data[start:])
                return out
            self._append(data[start:idx])
            frame = self._finish()
            if frame is not None:
                out.append(frame)
            start = idx + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflow or not chunk:
            return
        self._buf += chunk
        if len(self._buf) > MAX_ENCODED:
            self._overflow = True
            self._buf.clear()

    def _finish(self) -> Frame | None:
        enc, overflow = bytes(self._buf), self._overflow
        self._buf.clear()
        self._overflow = False
        if overflow:
            self.counts["oversize"] += 1
            return None
        if not enc:
            self.counts["empty"] += 1
            return None
        return self._parse(enc)

    def _drop(self, reason: str) -> None:
        self.counts[reason] += 1

    def _parse(self, enc: bytes) -> Frame | None:
        try:
            raw = cobs_decode(enc)
        except CobsError:
            return self._drop("cobs")
        if len(raw) > MAX_FRAME:
            return self._drop("oversize")
        if len(raw) < MIN_FRAME:
            return self._drop("undersize")
        body, (crc,) = raw[:-4], struct.unpack("<I", raw[-4:])
        if zlib.crc32(body) & 0xFFFFFFFF != crc:
            return self._drop("crc")
        ver, mtype, seq = struct.unpack_from("<BBH", body)
        if ver != VERSION:
            if mtype == HELLO and len(body) - 4 >= 12:
                try:
                    self.foreign_hello = (ver, _unpack_payload(HELLO, body[4:], None))
                except (struct.error, IndexError):
                    pass
            return self._drop("version")
        if mtype not in TYPE_NAMES or mtype not in self.accept:
            return self._drop("type")
        payload = body[4:]
        want = payload_len(mtype, self.shape, payload)
        if want is None:
            return self._drop("before_hello")
        if len(payload) != want:
            return self._drop("length")
        try:
            msg = _unpack_payload(mtype, payload, self.shape)
        except (struct.error, KeyError, IndexError):
            return self._drop("length")
        self.counts["ok"] += 1
        return Frame(seq, msg)


DEVICE_TO_HOST = (HELLO, TELEM, ACK, NACK)
HOST_TO_DEVICE = (ARM, CMD, VENT, PING)
