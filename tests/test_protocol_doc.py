"""docs/protocol.md against the codec: its worked examples, message sizes, type codes, fault bits, NACK reasons."""
from __future__ import annotations

import re
import zlib
from pathlib import Path

import pytest

from tracker_lite.hw import protocol as P

DOC = (Path(__file__).resolve().parents[1] / "docs" / "protocol.md").read_text(encoding="utf-8")
SHAPE = P.Shape(n=1, m=2)                       # the paper's rigs, the sizes the page quotes

# the messages the page's worked examples describe in words: (message, seq)
EXAMPLES = {
    "cmd": (P.Cmd(ttl_ms=250, ref_t_ms=123456, pressure=(1200, 0)), 7),
    "telem": (P.Telem(t_ms=123456, state=1, faults=0, last_cmd_seq=7, angle=(2512,), pressure=(1187, 3)), 42),
}
SAMPLES = {                                     # one of each message, for the sizes
    "HELLO": P.Hello(1, 1, 1, 2, 100, 300, (4000, 4000)), "TELEM": EXAMPLES["telem"][0], "ACK": P.Ack(3, P.ARM),
    "NACK": P.Nack(3, P.CMD, 1), "ARM": P.Arm((3000, 3000), (0,), (4000,), (2000, 2000)), "CMD": EXAMPLES["cmd"][0],
    "VENT": P.Vent(), "PING": P.Ping(),
}


def _example(name: str) -> dict[str, str]:
    m = re.search(rf"<!-- example: {name} -->.*?```\n(.*?)```", DOC, re.S)
    assert m, f"docs/protocol.md has no worked example {name!r}"
    return dict(line.split(":", 1) for line in m.group(1).strip().splitlines())


def _hex(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_worked_example_is_what_the_codec_sends(name):
    msg, seq = EXAMPLES[name]
    ex = _example(name)
    wire = P.encode(msg, seq, SHAPE)
    assert _hex(ex["wire"]) == wire
    frame = _hex(ex["frame"])
    assert P.cobs_encode(frame) + b"\x00" == wire
    crc = zlib.crc32(frame[:-4]) & 0xFFFFFFFF
    assert int(ex["crc"], 16) == crc and frame[-4:] == crc.to_bytes(4, "little")
    [got] = P.FrameDecoder(SHAPE).feed(wire)
    assert (got.seq, got.msg) == (seq, msg)


def test_crc_check_value_quoted_on_the_page():
    assert "0xCBF43926" in DOC and zlib.crc32(b"123456789") == 0xCBF43926


def test_every_message_its_type_code_and_payload_size():
    heads = re.findall(r"\*\*([A-Z]+)\*\* \(type 0x([0-9a-f]{2})\), ([^\n]*?)(?: bytes(?: \((\d+)\))?|payload)", DOC)
    found = {name: (int(code, 16), int(paren) if paren else int(size) if size.isdigit() else 0)
             for name, code, size, paren in heads}
    assert set(found) == set(P.TYPE_NAMES.values())
    for name, (code, size) in found.items():
        assert P.TYPE_NAMES[code] == name
        payload = len(P.cobs_decode(P.encode(SAMPLES[name], 0, SHAPE)[:-1])) - 8
        assert size == payload, f"{name}: the page says {size} payload bytes, the codec sends {payload}"


def test_fault_bits_and_nack_reasons_match_the_codec():
    bits = {int(b, 16) for b in re.findall(r"^\| (0x[0-9a-f]{4}) \|", DOC, re.M)}
    assert bits == set(P.FAULT_NAMES)
    section = DOC[DOC.index("**NACK**"):DOC.index("### Host to device")]
    reasons = {int(r) for r in re.findall(r"^\| (\d) \|", section, re.M)}
    assert reasons == set(P.NACK_NAMES)


def test_files_the_page_names_exist():
    root = Path(__file__).resolve().parents[1]
    for rel in set(re.findall(r"`((?:tests|tracker_lite)/[\w/.]+\.py)`", DOC)):
        assert (root / rel).is_file(), rel
