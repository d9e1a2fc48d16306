"""Interop with an implementation nobody here wrote: the tinyos3 package's ``tos.HDLC``.

tinyos3 is a test-only dependency and is never copied into snapd. Its ``HDLC.read()`` only prints
a warning on a bad CRC (it does not reject the frame), so it is an oracle for encoding and for
acceptance of good frames, not for rejection.
"""

from __future__ import annotations

import asyncio
import contextlib
import io
import os
import tty

from hypothesis import given
from hypothesis import strategies as st
from tinyos3 import tos

from snapd.wire import frames
from tests.timeouts import scaled

u8 = st.integers(0, 0xFF)
u16 = st.integers(0, 0xFFFF)
packets = st.builds(frames.AmPacket, u16, u16, u8, u8, st.binary(max_size=frames.DEFAULT_MTU))


class ByteSource:
    """The byte source tos.HDLC reads from and writes to, in memory."""

    def __init__(self, data: bytes = b"") -> None:
        self.inbox = list(data)
        self.written: list[int] = []
        self.debug = False
        self._ts: float | None = None
        self._timeout: float | None = None

    def getByte(self) -> int:
        if not self.inbox:
            raise tos.Timeout
        return self.inbox.pop(0)

    def putBytes(self, data: list[int]) -> None:
        self.written.extend(data)

    def getTimeout(self) -> float | None:
        return self._timeout

    def setTimeout(self, timeout: float | None) -> None:
        self._timeout = timeout


def _tinyos_read(wire: bytes) -> tuple[list[int], str]:
    """tos.HDLC's reading of ``wire``: the frame's body, and what it printed (its CRC warning)."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        packet = tos.HDLC(ByteSource(wire)).read()
    assert packet is not None
    data: list[int] = packet.data
    return data, printed.getvalue()


@given(seq=u8, packet=packets)
def test_tinyos_host_frames_decode_in_snapd(seq: int, packet: frames.AmPacket) -> None:
    source = ByteSource()
    tos.HDLC(source).write(list(packet.to_bytes()), seq)
    wire = bytes(source.written)
    assert frames.FrameDecoder().feed(wire) == [frames.HostFrame(seq=seq, packet=packet)]
    assert frames.encode_frame(frames.HostFrame(seq=seq, packet=packet)) == wire


@given(packet=packets)
def test_snapd_mote_frames_decode_in_tinyos(packet: frames.AmPacket) -> None:
    wire = frames.encode_frame(frames.MoteFrame(packet=packet))
    body, printed = _tinyos_read(wire)
    assert "wrong CRC" not in printed
    frame = tos.NoAckDataFrame(body)
    assert (frame.protocol, frame.dispatch) == (frames.P_PACKET_NO_ACK, frames.DISPATCH_AM)
    am = tos.ActiveMessage(frame.data)
    assert (am.destination, am.source, am.length, am.group, am.type) == (
        packet.dest,
        packet.src,
        len(packet.payload),
        packet.group,
        packet.am_type,
    )
    assert bytes(am.data) == packet.payload


@given(seq=u8)
def test_snapd_acks_decode_in_tinyos(seq: int) -> None:
    body, printed = _tinyos_read(frames.encode_frame(frames.AckFrame(seq)))
    ack = tos.AckFrame(body)
    assert (ack.protocol, ack.seqno) == (frames.P_ACK, seq)
    assert "wrong CRC" not in printed


@given(st.binary(max_size=64))
def test_crc_and_escaping_agree_with_tinyos(data: bytes) -> None:
    hdlc = tos.HDLC(ByteSource())
    assert frames.crc16(data) == hdlc._crc16(0, list(data))
    assert frames.escape(data) == bytes(hdlc._escape(list(data)))
    assert frames.unescape(frames.escape(data)) == bytes(hdlc._unescape(list(frames.escape(data))))


def test_tinyos_flags_a_bad_crc_that_snapd_rejects() -> None:
    wire = bytearray(frames.encode_frame(frames.AckFrame(0x11)))
    wire[2] ^= 0x01
    _, printed = _tinyos_read(bytes(wire))
    assert "wrong CRC" in printed
    decoder = frames.FrameDecoder()
    assert decoder.feed(bytes(wire)) == []
    assert decoder.stats.dropped == {"bad_crc": 1}


async def test_tinyos_serial_on_a_real_pty_talks_to_the_fake_relay() -> None:
    """tinyos3's own Serial + HDLC as the host on the pty slave, snapd's frame code on the master."""
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    try:
        serial_port = await asyncio.to_thread(tos.Serial, name, 57600, readTimeout=5)
        hdlc = tos.HDLC(serial_port)
        packet = frames.AmPacket(0xFFFF, 0x0000, frames.DEFAULT_GROUP, 0x64, b"\x00\x00")
        await asyncio.to_thread(hdlc.write, list(packet.to_bytes()), 0x7E)  # a seq that needs escaping
        got = b""
        decoder = frames.FrameDecoder()
        decoded: list[frames.Frame] = []
        async with asyncio.timeout(scaled(5)):
            while not decoded:
                got = await asyncio.to_thread(os.read, master, 256)
                decoded = decoder.feed(got)
        assert decoded == [frames.HostFrame(seq=0x7E, packet=packet)]
        os.write(master, frames.encode_frame(frames.AckFrame(0x7E)))
        reply = await asyncio.to_thread(hdlc.read)
        assert tos.AckFrame(reply.data).seqno == 0x7E
        serial_port._s.close()
    finally:
        os.close(master)
        os.close(slave)


def test_the_golden_host_frame_is_what_tinyos_writes() -> None:
    source = ByteSource()
    tos.HDLC(source).write([0xBE, 0xEF, 0x00, 0x01, 0x04, 0x7D, 0x06, 0x01, 0x02, 0x03, 0x7E], 0x11)
    assert bytes(source.written).hex(" ") == "7e 44 11 00 be ef 00 01 04 7d 5d 06 01 02 03 7d 5e 59 cb 7e"
