"""Property tests of the frame codec: round trips, resync after junk, chunking, bounded buffer."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from snapd.wire import frames as f

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
packets = st.builds(f.AmPacket, u16, u16, u8, u8, st.binary(max_size=f.DEFAULT_MTU))
any_frame: st.SearchStrategy[f.Frame] = st.one_of(
    st.builds(f.HostFrame, u8, packets), st.builds(f.MoteFrame, packets), st.builds(f.AckFrame, u8)
)
junk_without_sync = st.binary(max_size=200).map(lambda b: b.replace(b"\x7e", b""))


@given(st.binary(max_size=300))
def test_escaping_round_trips_and_hides_every_sync(data: bytes) -> None:
    escaped = f.escape(data)
    assert f.SYNC not in escaped
    assert f.unescape(escaped) == data


@given(st.lists(any_frame, max_size=8))
def test_frames_round_trip(frames_in: list[f.Frame]) -> None:
    wire = b"".join(map(f.encode_frame, frames_in))
    decoder = f.FrameDecoder()
    assert decoder.feed(wire) == frames_in
    assert decoder.stats.dropped == {}


@given(junk_without_sync, any_frame)
def test_junk_then_a_frame_gives_exactly_that_frame(junk: bytes, frame: f.Frame) -> None:
    assert f.FrameDecoder().feed(junk + f.encode_frame(frame)) == [frame]


@given(st.binary(max_size=200), any_frame)
def test_any_junk_then_a_frame_ends_with_that_frame(junk: bytes, frame: f.Frame) -> None:
    decoded = f.FrameDecoder().feed(junk + f.encode_frame(frame))
    assert decoded[-1] == frame


@given(st.lists(any_frame, min_size=1, max_size=5), st.data())
def test_chunking_does_not_matter(frames_in: list[f.Frame], data: st.DataObject) -> None:
    wire = b"".join(map(f.encode_frame, frames_in))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(wire)), max_size=12)))
    decoder = f.FrameDecoder()
    out: list[f.Frame] = []
    for start, end in zip([0, *cuts], [*cuts, len(wire)], strict=True):
        out += decoder.feed(wire[start:end])
    assert out == frames_in


@given(st.lists(st.binary(max_size=400), max_size=20))
def test_the_decoder_never_raises_and_its_buffer_stays_capped(chunks: list[bytes]) -> None:
    decoder = f.FrameDecoder()
    for chunk in chunks:
        decoder.feed(chunk)
        assert len(decoder._buf) <= f.max_wire_length(f.DEFAULT_MTU)
    assert decoder.feed(f.encode_frame(f.AckFrame(1)))[-1:] == [f.AckFrame(1)]


def _with_crc(body: bytes) -> bytes:
    crc = f.crc16(body)
    return body + bytes((crc & 0xFF, crc >> 8))


@pytest.mark.parametrize(
    ("raw", "error", "text"),
    [
        (b"\x43\x01\x02", f.TooShort, "frame too short: 3 bytes, at least 4 needed"),
        (_with_crc(b"\x99\x01"), f.UnknownProtocol, "unknown protocol byte 0x99"),
        (_with_crc(b"\x45\x01" + bytes(7)), f.UnknownDispatch, "unknown dispatch byte 0x01"),
        (_with_crc(b"\x45\x00\x00\x00\x00\x01\x03\x22\x60\xaa"), f.LengthMismatch, "says 3 payload bytes"),
        (_with_crc(b"\x45\x00\x00\x00\x00\x01"), f.TooShort, "frame too short"),
        (_with_crc(b"\x43\x01\x02"), f.LengthMismatch, "frame carries 1"),
    ],
)
def test_malformed_frames_raise_errors_naming_the_fault(
    raw: bytes, error: type[f.FrameError], text: str
) -> None:
    with pytest.raises(error, match=text):
        f.parse_frame(raw)
    decoder = f.FrameDecoder()
    assert decoder.feed(b"\x7e" + f.escape(raw) + b"\x7e") == []
    assert decoder.stats.dropped == {error.reason: 1}


def test_a_reset_starts_over_without_counting_a_resync_for_clean_starts() -> None:
    decoder = f.FrameDecoder()
    ack = f.encode_frame(f.AckFrame(9))
    assert decoder.feed(b"junk" + ack) == [f.AckFrame(9)]
    assert decoder.stats.resyncs == 1
    decoder.feed(ack[:3])  # a frame cut off by an unplug
    decoder.reset()
    assert decoder.feed(ack) == [f.AckFrame(9)]  # the new connection starts clean
    assert decoder.stats.resyncs == 1
    assert decoder.stats.dropped == {}
    assert decoder.feed(b"\x01\x02") == []
    decoder.reset()
    assert decoder.feed(b"\x03" + ack) == [f.AckFrame(9)]
    assert decoder.stats.resyncs == 2
