"""The C firmware against the Python emulator, step by step: any difference fails.

Hypothesis drives both devices' pure rules (`emulator.Firmware` and the C core through
`devices.CFirmware`) with the same random sessions (host frames, raw bytes with damaged frames,
sensor samples, the clock running on), and after every step compares what each sent back, its
state (armed, faults, last_cmd_seq), what its valves hold, its slew counter and its vent log.
It also fuzzes the C decoder with random and mutated byte streams: never a crash, every bad frame
counted exactly as the host's codec counts it, and decoding resumes at the next delimiter.
The watchdog is served as the emulators serve it: fired at its own due ms before anything later.
"""
from __future__ import annotations

import random
import struct
import zlib

from hypothesis import Phase, given, settings, strategies as st

from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import Firmware
from devices import CFirmware, require_firmware
from hypothesis_profiles import examples

SHAPE = P.Shape(1, 2)
# no shrinking: on a 40-step session it can outlast the test's time limit (tests/hw/conftest.py), which
# ends the whole run; the assertion names the step, the operation and the device time instead
PHASES = [Phase.explicit, Phase.reuse, Phase.generate]
u16 = st.integers(0, 0xFFFF)
pressure = st.one_of(st.integers(0, 4500), st.sampled_from([0, 1, 3000, 3999, 4000, 4001, 0xFFFF]))
angle = st.one_of(st.integers(-6000, 6000), st.sampled_from([-32768, 32767, -1000, 1000, 999, 1001]))

any_arm = st.builds(lambda p, lo, hi, s: P.Arm(p, (lo,), (hi,), s),
                    st.tuples(pressure, pressure), angle, angle,
                    st.tuples(st.one_of(st.integers(0, 1200), st.just(0)), st.integers(0, 1200)))
good_arm = st.builds(lambda p, lo, hi, s: P.Arm(p, (lo,), (hi,), s),
                     st.tuples(st.integers(500, 4000), st.integers(500, 4000)), st.integers(-6000, -600),
                     st.integers(600, 6000), st.tuples(st.integers(1, 4000), st.integers(1, 4000)))
arm = st.one_of(good_arm, any_arm)
good_cmd = st.tuples(st.one_of(st.integers(1, 1000), st.sampled_from([1, 250, 1000])),
                     st.one_of(st.integers(0, 300), st.sampled_from([0, 250, 251])),
                     st.tuples(st.integers(0, 4000), st.integers(0, 4000)))
any_cmd = st.tuples(st.one_of(st.integers(0, 1100), st.sampled_from([0, 250, 1000, 1001])),
                       st.one_of(st.integers(-50, 1200), st.sampled_from([-1, 0, 250, 251, 1000])),
                       st.tuples(pressure, pressure))
cmd_fields = st.one_of(good_cmd, good_cmd, any_cmd)
host_msg = st.one_of(arm, cmd_fields, st.just(P.Vent()), st.just(P.Ping()))


def _raw_frame(draw_bytes: bytes, ver: int, mtype: int, seq: int) -> bytes:
    body = struct.pack("<BBH", ver, mtype, seq) + draw_bytes
    return P.cobs_encode(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"


@st.composite
def damaged(draw) -> bytes:
    """Bytes that break one rule of docs/protocol.md section 2.3 (or several), or plain garbage."""
    kind = draw(st.sampled_from(["flip", "cut", "version", "type", "length", "garbage", "zeros", "long"]))
    good = P.encode(P.Cmd(250, 0, (100, 0)), draw(u16), SHAPE)
    if kind == "flip":
        b = bytearray(good)
        i = draw(st.integers(0, len(b) - 2))
        b[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if kind == "cut":
        return good[:draw(st.integers(1, len(good) - 2))] + b"\x00"
    if kind == "version":
        return _raw_frame(b"", draw(st.integers(0, 255).filter(lambda v: v != P.VERSION)), P.PING, 1)
    if kind == "type":
        return _raw_frame(b"", P.VERSION, draw(st.sampled_from([0x00, 0x01, 0x02, 0x03, 0x04, 0x14, 0x7F, 0xFF])), 1)
    if kind == "length":
        return _raw_frame(draw(st.binary(min_size=1, max_size=20)), P.VERSION,
                          draw(st.sampled_from([P.ARM, P.CMD, P.VENT, P.PING])), 1)
    if kind == "zeros":
        return b"\x00" * draw(st.integers(1, 4))
    if kind == "long":
        return draw(st.binary(min_size=60, max_size=200)).replace(b"\x00", b"\x01") + b"\x00"
    return draw(st.binary(max_size=80))


op = st.one_of(
    st.tuples(st.just("frame"), host_msg, st.integers(0, 40)),
    st.tuples(st.just("frame"), arm, st.integers(0, 0)),
    st.tuples(st.just("frame"), cmd_fields, st.integers(0, 30)),      # CMDs, most often
    st.tuples(st.just("frame"), cmd_fields, st.integers(0, 30)),
    st.tuples(st.just("frame"), cmd_fields, st.integers(0, 30)),
    st.tuples(st.just("bytes"), st.one_of(damaged(), st.lists(damaged(), min_size=1, max_size=12).map(b"".join))),
    st.tuples(st.just("sample"), st.one_of(st.integers(-500, 500), angle),
              st.one_of(st.tuples(st.integers(0, 600), st.integers(0, 600)), st.tuples(pressure, pressure)),
              st.sampled_from([0] * 8 + [P.F_ANGLE_SENSOR, P.F_PRESSURE_SENSOR])),
    st.tuples(st.just("wait"),),
)
session = st.tuples(st.tuples(st.just(0), st.tuples(st.just("frame"), good_arm, st.just(0))),   # armed at first
                    st.lists(st.tuples(st.one_of(st.integers(0, 120), st.integers(0, 120), st.integers(0, 400)), op), min_size=5,
                             max_size=40)).map(lambda t: [t[0]] + t[1])


def _serve_watchdog(fw, now: int) -> None:
    due = fw.watchdog_due()
    if due is not None and due <= now:
        fw.expire(due)


def _same(msgs):
    """Replies with HELLO's boot_id (random per device) blanked."""
    return [P.Hello(0, *list(vars(m).values())[1:]) if isinstance(m, P.Hello) else m for m in msgs]


def _state(fw, now):
    return (fw.armed, fw.faults, fw.last_cmd_seq, fw.applied(now), fw.slew_limited, list(fw.vent_log))


@settings(max_examples=examples(200), deadline=None, phases=PHASES)
@given(session, st.integers(0, 2 ** 16 - 1))
def test_c_core_behaves_as_the_emulator(steps, seq0):
    require_firmware()
    py, c = Firmware(rng=random.Random(1)), CFirmware(rng=random.Random(2))
    decoder = P.FrameDecoder(SHAPE, accept=P.HOST_TO_DEVICE)
    now, seq = 0, seq0
    for k, (dt, (kind, *args)) in enumerate(steps):
        now += dt
        for fw in (py, c):
            _serve_watchdog(fw, now)
        if kind == "frame":
            msg, back = args
            if isinstance(msg, tuple):                            # a CMD: ref_t_ms relative to now
                ttl, age, p = msg
                msg = P.Cmd(ttl, max(0, now - age), p)
            seq = (seq + 1) & 0xFFFF
            s = (seq - back) & 0xFFFF if back > 30 else seq       # now and then an old seq
            data = P.encode(msg, s, SHAPE)                       # through the decoder, behind any partial frame
            replies = py.receive(decoder, data, now), c.feed(data, now)
        elif kind == "bytes":
            replies = py.receive(decoder, args[0], now), c.feed(args[0], now)
        elif kind == "sample":
            a, p, cond = args
            py.conditions = c.conditions = cond
            py.check(now, (a,), p)
            c.check(now, (a,), p)
            replies = [], []
        else:
            replies = [], []
        assert _same(replies[0]) == _same(replies[1]), (k, kind, args, now)
        assert _state(py, now) == _state(c, now), (k, kind, args, now)
        assert py.telem(now, (0,), (0, 0)) == c.telem(now, (0,), (0, 0))
    counts = c.rx_counts
    assert {r: counts[r] for r in P.DROP_REASONS + ("ok", "empty")} == \
        {r: decoder.counts[r] for r in P.DROP_REASONS + ("ok", "empty")}


@settings(max_examples=examples(200), deadline=None, phases=PHASES)
@given(st.lists(st.one_of(damaged(), st.binary(max_size=100),
                          st.builds(lambda m, s: P.encode(m, s, SHAPE),
                                    st.sampled_from([P.Ping(), P.Vent(), P.Cmd(250, 0, (1, 2)),
                                                     P.Arm((1, 1), (-1,), (1,), (1, 1))]), u16)),
                max_size=30).map(b"".join), st.integers(0, 200))
def test_decoder_fuzz_counts_every_bad_frame_and_resumes_at_the_next_delimiter(stream, cut):
    require_firmware()
    c = CFirmware()
    ref = P.FrameDecoder(SHAPE, accept=P.HOST_TO_DEVICE)
    cut = min(cut, len(stream))
    c.feed(stream[:cut], 0)                                      # split reads
    c.feed(stream[cut:], 0)
    ref.feed(stream)
    counts = c.rx_counts
    assert {r: counts[r] for r in P.DROP_REASONS + ("ok", "empty")} == \
        {r: ref.counts[r] for r in P.DROP_REASONS + ("ok", "empty")}
    assert sum(v for k, v in counts.items()) == stream.count(0)  # every delimiter classified once
    ok = counts["ok"]
    replies = c.feed(b"\x00" + P.encode(P.Ping(), 7, SHAPE), 1)    # resumes at the next delimiter
    assert c.rx_counts["ok"] >= ok + 1 and any(isinstance(m, (P.Hello, P.Ack)) for m in replies)
