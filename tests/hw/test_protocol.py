"""The pure codec: COBS, CRC-32, every message, every drop rule of docs/protocol.md section 2."""
from __future__ import annotations

import struct
import zlib

import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.hw import protocol as P
from faults import BAD_FRAMES, GOOD_FRAME
from hypothesis_profiles import examples

SHAPE = P.Shape(1, 2)
MESSAGES = [
    P.Hello(0xDEADBEEF, 3, 1, 2, 100, 300, (4000, 3500)),
    P.Telem(123456, 1, P.F_WATCHDOG | P.F_VENT_REQUESTED, 65535, (-2500,), (0, 3000)),
    P.Ack(17, P.ARM),
    P.Nack(18, P.CMD, P.R_STALE_SEQ),
    P.Arm((3000, 3000), (-3500,), (5000,), (2000, 100)),
    P.Cmd(250, 123456, (1234, 0)),
    P.Vent(),
    P.Ping(),
]


def test_crc_is_ieee_crc32_check_value():
    assert zlib.crc32(b"123456789") == 0xCBF43926


def test_cobs_known_vectors():
    assert P.cobs_encode(b"") == b"\x01"
    assert P.cobs_encode(b"\x00") == b"\x01\x01"
    assert P.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert P.cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"


@settings(max_examples=examples(200), deadline=None)
@given(st.binary(max_size=600))
def test_cobs_round_trip_and_no_zero(data):
    enc = P.cobs_encode(data)
    assert 0 not in enc
    assert P.cobs_decode(enc) == data


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(msg):
    dec = P.FrameDecoder(SHAPE)
    frames = dec.feed(P.encode(msg, 65535, SHAPE))
    assert frames == [P.Frame(65535, msg)]
    assert dec.counts["ok"] == 1 and dec.dropped == 0


def test_frame_layout_matches_protocol():
    wire = P.encode(P.Cmd(250, 123456, (1000, 5)), 0x1234, SHAPE)
    assert wire.endswith(b"\x00") and 0 not in wire[:-1]
    raw = P.cobs_decode(wire[:-1])
    assert raw[:4] == bytes([2, 0x11, 0x34, 0x12])                 # ver, type, seq little-endian
    assert raw[4:-4] == struct.pack("<HIHH", 250, 123456, 1000, 5)  # ttl_ms, ref_t_ms, pressure x m
    assert struct.unpack("<I", raw[-4:])[0] == zlib.crc32(raw[:-4])


def test_fixed_point_units():
    assert P.angle_to_wire(12.345) == 1234 or P.angle_to_wire(12.345) == 1235
    assert P.angle_from_wire(-2500) == pytest.approx(-25.0)
    assert P.pressure_from_wire(3000) == pytest.approx(300.0)
    assert P.pressure_limit_to_wire(300.0) == 3000
    assert P.pressure_limit_to_wire(300.09) == 3000              # rounds down, never above the limit
    with pytest.raises(ValueError):
        P.angle_to_wire(float("nan"))
    with pytest.raises(ValueError):
        P.angle_to_wire(400.0)                                   # beyond i16 in 0.01 deg


@pytest.mark.parametrize("kpa, want", [(float("nan"), 0), (float("inf"), 0), (-5.0, 0), (1e300, 3000),
                                       (299.99, 2999), (123.45, 1234), (0.0, 0)])
def test_pressure_command_clamped_on_the_wire(kpa, want):
    assert P.pressure_cmd_to_wire(kpa, 3000) == want


def test_seq_newer_wraps():
    assert P.seq_newer(1, 0) and P.seq_newer(0, 65535) and P.seq_newer(32767, 65535)
    assert not P.seq_newer(5, 5) and not P.seq_newer(4, 5) and not P.seq_newer(65535, 0)


GOOD, BAD = GOOD_FRAME, BAD_FRAMES


@pytest.mark.parametrize("reason", sorted(BAD))
def test_each_drop_rule_is_counted_and_decoding_resumes(reason):
    dec = P.FrameDecoder(SHAPE)
    frames = dec.feed(GOOD + BAD[reason] + GOOD)
    assert len(frames) == 2
    assert dec.counts[reason] == 1 and dec.dropped == 1


def test_garbage_and_zero_runs_are_harmless():
    dec = P.FrameDecoder(SHAPE)
    frames = dec.feed(b"\x00" * 50 + b"ets Jun  8 2016 rst:0x1 boot" + b"\x00" + GOOD + b"\x00" * 7 + GOOD)
    assert len(frames) == 2
    assert dec.counts["empty"] == 57 and dec.dropped == 1


def test_long_garbage_without_delimiter_is_one_oversize_drop():
    dec = P.FrameDecoder(SHAPE)
    assert dec.feed(b"\x55" * 10_000) == []
    assert dec.feed(b"\x00" + GOOD) and dec.counts["oversize"] == 1


def test_frames_split_across_reads():
    dec = P.FrameDecoder(SHAPE)
    stream = GOOD * 3
    got = [f for b in stream for f in dec.feed(bytes([b]))]
    assert len(got) == 3


def test_before_hello_frames_needing_shape_are_not_errors():
    dec = P.FrameDecoder(None)
    assert dec.feed(GOOD) == [] and dec.counts["before_hello"] == 1 and dec.dropped == 0
    hello = P.encode(MESSAGES[0], 0)
    assert isinstance(dec.feed(hello)[0].msg, P.Hello)


@settings(max_examples=examples(150), deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=80), st.sampled_from([GOOD, *BAD.values(), b"\x00" * 9])),
                max_size=12))
def test_decoder_never_raises_and_yields_only_valid_frames(chunks):
    dec = P.FrameDecoder(SHAPE)
    stream = b"".join(chunks)
    for f in dec.feed(stream):                       # every frame yielded is genuine (valid CRC)
        assert P.encode(f.msg, f.seq, SHAPE)[:-1] in stream
    tail = dec.feed(b"\x00" + GOOD)                  # after any junk, the next delimited frame is read
    assert len(tail) == 1 and tail[0].seq == 1


def test_encode_refuses_values_that_do_not_fit():
    with pytest.raises(ValueError):
        P.encode(P.Cmd(250, 123456, (70000, 0)), 0, SHAPE)
    with pytest.raises(ValueError):
        P.encode(P.Cmd(250, 123456, (1,)), 0, SHAPE)


def test_describe_faults_names_every_bit():
    text = P.describe_faults(P.F_WATCHDOG | P.F_ANGLE_SENSOR | 0x8000)
    assert "watchdog" in text and "angle sensor" in text and "0x8000" in text
    assert P.describe_faults(0) == "none"
