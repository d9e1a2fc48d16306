from __future__ import annotations

import pytest

from snapd.wire import frames as f


def _hex(s: str) -> bytes:
    return bytes.fromhex(s.replace(" ", ""))


GOLDEN_HOST = _hex("7e 44 11 00 be ef 00 01 04 7d 5d 06 01 02 03 7d 5e 59 cb 7e")
GOLDEN_MOTE = _hex("7e 45 00 ff ff 00 07 02 00 42 10 20 b7 0d 7e")
GOLDEN_ACK = _hex("7e 43 11 8f 5a 7e")


def test_golden_host_frame_encodes_and_decodes() -> None:
    frame = f.HostFrame(seq=0x11, packet=f.AmPacket(0xBEEF, 0x0001, 0x7D, 0x06, bytes([1, 2, 3, 0x7E])))
    assert f.encode_frame(frame) == GOLDEN_HOST
    assert f.FrameDecoder().feed(GOLDEN_HOST) == [frame]


def test_golden_mote_frame_encodes_and_decodes() -> None:
    frame = f.MoteFrame(packet=f.AmPacket(0xFFFF, 0x0007, 0x00, 0x42, bytes([0x10, 0x20])))
    assert f.encode_frame(frame) == GOLDEN_MOTE
    assert f.FrameDecoder().feed(GOLDEN_MOTE) == [frame]


def test_golden_ack_encodes_and_decodes() -> None:
    assert f.encode_frame(f.AckFrame(0x11)) == GOLDEN_ACK
    assert f.FrameDecoder().feed(GOLDEN_ACK) == [f.AckFrame(0x11)]


def test_bad_crc_names_expected_and_got() -> None:
    raw = f.unescape(GOLDEN_ACK[1:-1])
    corrupted = raw[:-1] + bytes([raw[-1] ^ 0xFF])
    with pytest.raises(f.BadCrc, match="expected 0x5a8f, got 0xa58f"):
        f.parse_frame(corrupted)


def test_decoder_counts_and_survives_garbage() -> None:
    dec = f.FrameDecoder()
    stream = b"\x01\x02garbage" + GOLDEN_ACK + b"\x7e\x43\x11\x00\x00\x7e" + GOLDEN_MOTE
    frames = dec.feed(stream)
    assert frames == [f.AckFrame(0x11), f.MoteFrame(packet=f.AmPacket(0xFFFF, 7, 0, 0x42, b"\x10\x20"))]
    assert dec.stats.dropped == {"bad_crc": 1}
    assert dec.stats.resyncs == 1


def test_decoder_caps_its_buffer() -> None:
    dec = f.FrameDecoder()
    dec.feed(b"\x7e" + b"\x41" * 10_000)
    assert len(dec._buf) <= f.max_wire_length(f.DEFAULT_MTU)
    assert dec.feed(GOLDEN_ACK) == [f.AckFrame(0x11)]
    assert dec.stats.dropped["too_long"] == 1


def test_oversized_payload_is_too_long() -> None:
    frame = f.MoteFrame(packet=f.AmPacket(0, 1, 0x22, 0x67, bytes(29)))
    dec = f.FrameDecoder()
    assert dec.feed(f.encode_frame(frame)) == []
    assert dec.stats.dropped == {"too_long": 1}
    assert f.FrameDecoder(mtu=29).feed(f.encode_frame(frame)) == [frame]
