"""The ten messages: round trips for every one, sizes and bytes per docs/protocol.md, errors that name them."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from snapd.wire import frames
from snapd.wire import messages as m

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
i16 = st.integers(-0x8000, 0x7FFF)
exchanges = st.builds(m.Exchange, u16, u16, i16, i16)

MESSAGES: dict[type[m.Message], st.SearchStrategy[m.Message]] = {
    m.Discover: st.builds(m.Discover, u16, u16),
    m.Announce: st.builds(m.Announce, u16, u8, u8, u16, u8, u8, st.none() | st.integers(1, 0xFF)),
    m.Configure: st.builds(m.Configure, u8, u8, u16, u16),
    m.SetActive: st.builds(m.SetActive, u16, u16, u16, u16, u8),
    m.SetPassive: st.builds(m.SetPassive, u16),
    m.Poll: st.builds(m.Poll, u16, u16),
    m.PollReply: st.builds(m.PollReply, u16, u16, i16),
    m.RssiReport: st.builds(m.RssiReport, u16, u8, st.lists(exchanges, min_size=1, max_size=3).map(tuple)),
    m.ActiveDone: st.builds(m.ActiveDone, u16, u16, u16, u16),
    m.Ack: st.builds(m.Ack, u8, u16, u8),
}

# docs/protocol.md section 5: (AM type, payload bytes) of each message.
TABLE: dict[type[m.Message], tuple[int, int]] = {
    m.Discover: (0x60, 4),
    m.Announce: (0x61, 8),
    m.Configure: (0x62, 6),
    m.SetActive: (0x63, 9),
    m.SetPassive: (0x64, 2),
    m.Poll: (0x65, 4),
    m.PollReply: (0x66, 6),
    m.ActiveDone: (0x68, 8),
    m.Ack: (0x69, 4),
}


def test_every_message_has_a_strategy() -> None:
    assert set(MESSAGES) == set(m.MESSAGE_TYPES.values())
    assert len(m.MESSAGE_TYPES) == 10


@pytest.mark.parametrize("cls", list(MESSAGES), ids=lambda c: c.__name__)
@given(data=st.data())
def test_round_trip_through_payload_and_frame(cls: type[m.Message], data: st.DataObject) -> None:
    message = data.draw(MESSAGES[cls])
    payload = message.to_payload()
    assert len(payload) <= frames.DEFAULT_MTU
    assert m.decode_message(cls.AM_TYPE, payload) == message
    packet = m.to_packet(message, dest=7, src=frames.SNAP_ADDRESS)
    (frame,) = frames.FrameDecoder().feed(frames.encode_frame(frames.HostFrame(3, packet)))
    assert isinstance(frame, frames.HostFrame)
    assert m.from_packet(frame.packet) == message


@pytest.mark.parametrize(("cls", "entry"), list(TABLE.items()), ids=lambda x: getattr(x, "__name__", ""))
def test_types_and_sizes_follow_the_protocol_table(cls: type[m.Message], entry: tuple[int, int]) -> None:
    am_type, size = entry
    assert am_type == cls.AM_TYPE
    if cls is m.Announce:  # version 2 appends one byte: 8 or 9 (docs/protocol.md 7.1)
        size += 1
        with pytest.raises(m.PayloadLengthError, match="expected 8 or 9"):
            m.decode_message(am_type, bytes(size - 2))
    with pytest.raises(m.PayloadLengthError, match=f"{cls.AM_TYPE.name}: payload of {size + 1} bytes"):
        m.decode_message(am_type, bytes(size + 1))
    if cls is not m.Announce:
        with pytest.raises(m.PayloadLengthError, match=f"expected {size}"):
            m.decode_message(am_type, bytes(size - 1))


def test_announce_version_2_carries_the_home_channel_and_never_channel_0() -> None:
    v1 = m.Announce(0x1234, 1, 1, 3000, 15, 0)
    assert len(v1.to_payload()) == 8
    assert v1.home_channel is None
    assert not v1.channels
    v2 = m.Announce(0x1234, 2, 1, 3000, 15, 0, home_channel=26)
    assert v2.to_payload().hex() == "1234020" + "10bb80f001a"
    assert v2.channels
    assert m.decode_message(m.AmType.ANNOUNCE, v2.to_payload()) == v2
    with pytest.raises(m.MessageError, match="home_channel 0 is not a channel"):
        m.decode_message(m.AmType.ANNOUNCE, bytes.fromhex("123402010bb80f0000"))
    with pytest.raises(m.MessageError, match="home_channel 0"):
        m.Announce(1, 2, 1, 3000, 15, 0, home_channel=0).to_payload()
    # version 2 without a home channel is not a version 2 that can change channels
    assert not m.Announce(1, 2, 1, 3000, 15, 0).channels


def test_payloads_are_big_endian_and_signed_where_the_table_says() -> None:
    assert m.SetActive(0x0102, 20, 1, 9, 3).to_payload().hex() == "010200140001000903"
    assert m.PollReply(1, 2, -70).to_payload().hex() == "00010002ffba"
    report = m.RssiReport(5, 0xFE, (m.Exchange(2, 7, -61, -64),))
    assert report.to_payload().hex() == "0005fe0100020007ffc3ffc0"
    assert m.Ack(0x63, 5, 1).to_payload().hex() == "63000501"


@pytest.mark.parametrize("count", [0, 4])
def test_rssi_report_carries_one_to_three_exchanges(count: int) -> None:
    entry = m.Exchange(1, 1, -50, -50)
    with pytest.raises(m.MessageError, match=f"1..3 exchanges, not {count}"):
        m.RssiReport(1, 0, (entry,) * count).to_payload()
    head = bytes([0, 1, 0, count])
    with pytest.raises(m.MessageError, match=f"RSSI_REPORT: count {count} outside 1..3"):
        m.decode_message(m.AmType.RSSI_REPORT, head + bytes(8 * count))


def test_rssi_report_length_must_match_its_count() -> None:
    with pytest.raises(
        m.PayloadLengthError, match=r"RSSI_REPORT: payload of 12 bytes, expected 20 \(count 2\)"
    ):
        m.decode_message(m.AmType.RSSI_REPORT, bytes([0, 1, 0, 2]) + bytes(8))
    with pytest.raises(m.PayloadLengthError, match="RSSI_REPORT: payload of 2 bytes"):
        m.decode_message(m.AmType.RSSI_REPORT, bytes(2))


def test_unknown_am_type_is_its_own_error() -> None:
    with pytest.raises(m.UnknownAmType, match="unknown AM type 0x42"):
        m.decode_message(0x42, b"")


def test_messages_are_immutable() -> None:
    msg = m.SetPassive(3)
    with pytest.raises(AttributeError):
        msg.round = 4  # type: ignore[misc]


def test_announce_relay_flag() -> None:
    assert m.Announce(1, 1, 1, 3000, 15, m.ANNOUNCE_FLAG_RELAY).is_relay
    assert not m.Announce(1, 1, 1, 3000, 15, 0x02).is_relay


@pytest.mark.parametrize(
    "message",
    [
        m.SetActive(70000, 1, 1, 2, 0),
        m.Configure(256, 0, 100, 50),
        m.PollReply(1, 1, 40000),
        m.RssiReport(1, 0, (m.Exchange(1, 1, -50, -40000),)),
        m.Discover(-1, 0),
    ],
    ids=lambda msg: type(msg).__name__,
)
def test_out_of_range_fields_are_message_errors_naming_the_message(message: m.Message) -> None:
    with pytest.raises(m.MessageError, match=f"{message.AM_TYPE.name}: a field is out of range"):
        message.to_payload()
