"""The TinyOS 2.x SerialForwarder protocol: packets over TCP, as TinyOS's ``sf`` serves them.

A connection opens with a version exchange: each side writes two bytes, ``U`` and a
sub-version (``" "`` here), and checks that the other's first byte is ``U``. After that, each
packet is one length byte followed by that many bytes. A packet is the serial packet without
the HDLC framing: the dispatch byte (0x00: active message), the AM header and the payload, as
``docs/protocol.md`` shows. The forwarder itself does the serial line's ACKs and resends, so a
packet written here gets no acknowledgement.

``PacketDecoder`` has the face of ``frames.FrameDecoder`` (``feed``, ``reset``, ``stats``), so
that ``SerialLink`` reads either with the same code.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

from snapd.wire import frames

VERSION = b"U"
SUBVERSION = b" "
HANDSHAKE_TIMEOUT_S = 5.0
MAX_PACKET = 255
"""A packet's length is one byte."""


class HandshakeError(OSError):
    """The peer did not open with the SerialForwarder version bytes."""


def encode_packet(packet: frames.AmPacket) -> bytes:
    """One packet as it goes over the SerialForwarder connection: length, dispatch, AM."""
    body = bytes((frames.DISPATCH_AM,)) + packet.to_bytes()
    if len(body) > MAX_PACKET:
        raise ValueError(f"a packet of {len(body)} bytes does not fit a SerialForwarder length byte")
    return bytes((len(body),)) + body


def parse_packet(body: bytes, mtu: int = frames.DEFAULT_MTU) -> frames.AmPacket:
    """The AM packet in one SerialForwarder packet (without its length byte); FrameError if not."""
    if not body:
        raise frames.TooShort(0, 1)
    if body[0] != frames.DISPATCH_AM:
        raise frames.UnknownDispatch(body[0])
    return frames.parse_am(body[1:], mtu)


async def exchange_versions(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, *, timeout_s: float = HANDSHAKE_TIMEOUT_S
) -> bytes:
    """Both sides' opening: write ``U `` and read the peer's two bytes; returns them.

    Raises HandshakeError when the peer's first byte is not ``U`` or it says nothing in time."""
    writer.write(VERSION + SUBVERSION)
    try:
        async with asyncio.timeout(timeout_s):
            await writer.drain()
        async with asyncio.timeout(timeout_s):
            partner = await reader.readexactly(2)
    except TimeoutError:
        raise HandshakeError(f"no SerialForwarder version bytes within {timeout_s} s") from None
    except asyncio.IncompleteReadError as err:
        raise HandshakeError(
            f"the peer closed the connection during the version exchange (sent {err.partial!r})"
        ) from None
    if partner[:1] != VERSION:
        raise HandshakeError(
            f"not a TinyOS 2.x SerialForwarder: it opened with {partner!r}, expected b'U' and a sub-version"
        )
    return partner


class PacketDecoder:
    """Streaming decoder of SerialForwarder packets into ``frames.MoteFrame`` values.

    It never raises: a packet that is not an active message, or whose AM header disagrees with
    its length, is dropped and counted by reason (the stream stays in step, since the length
    byte says where the next packet starts)."""

    def __init__(
        self,
        mtu: int = frames.DEFAULT_MTU,
        on_error: Callable[[frames.FrameError, bytes], None] | None = None,
    ) -> None:
        self.mtu = mtu
        self.stats = frames.DecoderStats()
        self._on_error = on_error
        self._buf = bytearray()

    def reset(self) -> None:
        """Forget a partial packet (after a reconnect); the counters are kept."""
        self._buf.clear()

    def feed(self, data: bytes) -> list[frames.Frame]:
        self.stats.bytes_in += len(data)
        self._buf += data
        out: list[frames.Frame] = []
        while self._buf and len(self._buf) > self._buf[0]:
            size = self._buf[0]
            body = bytes(self._buf[1 : 1 + size])
            del self._buf[: 1 + size]
            try:
                packet = parse_packet(body, self.mtu)
            except frames.FrameError as err:
                self.stats.bytes_dropped += 1 + size
                self._report(err, body)
                continue
            self.stats.frames += 1
            out.append(frames.MoteFrame(packet=packet))
        return out

    def _report(self, err: frames.FrameError, raw: bytes) -> None:
        self.stats.count_drop(err.reason)
        if self._on_error is not None:
            try:
                self._on_error(err, raw)
            except Exception:  # noqa: BLE001 - a faulty observer must not stall the reader
                self.stats.count_drop("observer_error")
