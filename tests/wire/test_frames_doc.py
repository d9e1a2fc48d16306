"""docs/protocol.md's golden vectors are what snapd's codec produces and accepts."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from snapd.wire import frames
from snapd.wire import messages as m

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
ROW = re.compile(r"^\| (?P<what>[^|]+) \| `(?P<hex>7e [0-9a-f ]+ 7e)` \|$", re.MULTILINE)
VECTORS = [(m_.group("what"), bytes.fromhex(m_.group("hex"))) for m_ in ROW.finditer(DOC.read_text())]


def test_the_doc_has_its_vectors() -> None:
    assert len(VECTORS) >= 13


@pytest.mark.parametrize(("what", "wire"), VECTORS, ids=[w for w, _ in VECTORS])
def test_each_vector_decodes_to_one_frame_and_reencodes_identically(what: str, wire: bytes) -> None:
    decoder = frames.FrameDecoder()
    (frame,) = decoder.feed(wire)
    assert decoder.stats.dropped == {}
    assert frames.encode_frame(frame) == wire
    if isinstance(frame, frames.AckFrame):
        assert f"seq 0x{frame.seq:02x}" in what
        return
    packet = frame.packet
    if packet.am_type in m.MESSAGE_TYPES:
        message = m.from_packet(packet)
        assert what.startswith(message.AM_TYPE.name)
        assert packet.group == frames.DEFAULT_GROUP
        direction = frames.HostFrame if packet.src == frames.SNAP_ADDRESS else frames.MoteFrame
        assert isinstance(frame, direction)


def test_the_radio_only_payloads_and_the_crc_check_value() -> None:
    text = DOC.read_text()
    assert f"`{m.Poll(7, 4).to_payload().hex(' ')}`" in text
    assert f"`{m.PollReply(7, 4, -64).to_payload().hex(' ')}`" in text
    assert "0x31C3" in text
    assert frames.crc16(b"123456789") == 0x31C3
