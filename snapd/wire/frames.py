"""TinyOS 2.x serial framing: bytes <-> typed frames, with no I/O.

The wire format is ``docs/protocol.md`` sections 1 and 2, byte-compatible with TinyOS 2.x
``SerialP`` / ``Packetizer.java``::

    frame = 0x7E escaped(body || crc_lo || crc_hi) 0x7E
    body  = 0x44 seq 0x00 am   (host -> mote, acknowledged)
          | 0x45 0x00 am       (mote -> host)
          | 0x43 seq           (ACK of a host frame)
    am    = dest:u16 src:u16 length:u8 group:u8 type:u8 payload[length]
"""

from __future__ import annotations

import binascii
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

SYNC = 0x7E
ESCAPE = 0x7D
ESCAPE_XOR = 0x20

P_ACK = 0x43
P_PACKET_ACK = 0x44
P_PACKET_NO_ACK = 0x45
DISPATCH_AM = 0x00

SNAP_ADDRESS = 0x0000
BROADCAST = 0xFFFF
DEFAULT_GROUP = 0x22
DEFAULT_MTU = 28
"""Largest AM payload accepted, in bytes (TinyOS's TOSH_DATA_LENGTH default)."""

_AM_HEADER = struct.Struct(">HHBBB")
_CRC_LEN = 2
_MIN_FRAME = 4
"""The shortest frame body with its CRC: an ACK (protocol, seq, crc_lo, crc_hi)."""


def crc16(data: bytes) -> int:
    """CRC-16-CCITT (poly 0x1021, init 0x0000, not reflected), as TinyOS computes it."""
    return binascii.crc_hqx(data, 0)


@dataclass(frozen=True, slots=True)
class AmPacket:
    """An active message: the AM header fields and its payload."""

    dest: int
    src: int
    group: int
    am_type: int
    payload: bytes

    def to_bytes(self) -> bytes:
        header = _AM_HEADER.pack(self.dest, self.src, len(self.payload), self.group, self.am_type)
        return header + self.payload


@dataclass(frozen=True, slots=True)
class HostFrame:
    """A host -> mote frame (P_PACKET_ACK): the relay answers it with an AckFrame."""

    seq: int
    packet: AmPacket

    def body(self) -> bytes:
        return bytes((P_PACKET_ACK, self.seq, DISPATCH_AM)) + self.packet.to_bytes()


@dataclass(frozen=True, slots=True)
class MoteFrame:
    """A mote -> host frame (P_PACKET_NO_ACK): no sequence byte, never acknowledged."""

    packet: AmPacket

    def body(self) -> bytes:
        return bytes((P_PACKET_NO_ACK, DISPATCH_AM)) + self.packet.to_bytes()


@dataclass(frozen=True, slots=True)
class AckFrame:
    """The relay's acknowledgement (P_ACK) of the host frame with this seq."""

    seq: int

    def body(self) -> bytes:
        return bytes((P_ACK, self.seq))


Frame = HostFrame | MoteFrame | AckFrame


class FrameError(ValueError):
    """A frame that cannot be decoded; ``reason`` is the counter it is tallied under."""

    reason = "malformed"


class BadCrc(FrameError):
    reason = "bad_crc"

    def __init__(self, expected: int, got: int) -> None:
        super().__init__(f"bad CRC: expected 0x{expected:04x}, got 0x{got:04x}")
        self.expected = expected
        self.got = got


class TooShort(FrameError):
    reason = "too_short"

    def __init__(self, length: int, minimum: int) -> None:
        super().__init__(f"frame too short: {length} bytes, at least {minimum} needed")
        self.length = length
        self.minimum = minimum


class TooLong(FrameError):
    reason = "too_long"

    def __init__(self, payload_length: int, mtu: int) -> None:
        super().__init__(f"frame too long: payload of {payload_length} bytes exceeds the MTU of {mtu}")
        self.payload_length = payload_length
        self.mtu = mtu


class UnknownProtocol(FrameError):
    reason = "unknown_protocol"

    def __init__(self, protocol: int) -> None:
        super().__init__(f"unknown protocol byte 0x{protocol:02x}")
        self.protocol = protocol


class UnknownDispatch(FrameError):
    reason = "unknown_dispatch"

    def __init__(self, dispatch: int) -> None:
        super().__init__(f"unknown dispatch byte 0x{dispatch:02x} (0x00, active message, expected)")
        self.dispatch = dispatch


class LengthMismatch(FrameError):
    reason = "length_mismatch"

    def __init__(self, declared: int, actual: int) -> None:
        super().__init__(f"AM length field says {declared} payload bytes, frame carries {actual}")
        self.declared = declared
        self.actual = actual


def escape(data: bytes) -> bytes:
    """Escape 0x7D and 0x7E as 0x7D, byte ^ 0x20 (0x7D first, so nothing is escaped twice)."""
    return data.replace(b"\x7d", b"\x7d\x5d").replace(b"\x7e", b"\x7d\x5e")


def unescape(data: bytes) -> bytes:
    """Undo escaping: 0x7D followed by any byte b stands for b ^ 0x20.

    A trailing lone 0x7D (nothing left to un-escape) is kept as is; the CRC then rejects it.
    """
    if ESCAPE not in data:
        return data
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        b = data[i]
        if b == ESCAPE and i + 1 < n:
            out.append(data[i + 1] ^ ESCAPE_XOR)
            i += 2
        else:
            out.append(b)
            i += 1
    return bytes(out)


def encode_frame(frame: Frame) -> bytes:
    """The frame as it goes on the wire: sync, escaped body and CRC (low byte first), sync."""
    body = frame.body()
    crc = crc16(body)
    return bytes((SYNC,)) + escape(body + bytes((crc & 0xFF, crc >> 8))) + bytes((SYNC,))


def parse_am(data: bytes, mtu: int = DEFAULT_MTU) -> AmPacket:
    """An AM header and its payload (``dest src length group type payload``); FrameError if not."""
    if len(data) < _AM_HEADER.size:
        raise TooShort(len(data), _AM_HEADER.size)
    dest, src, length, group, am_type = _AM_HEADER.unpack_from(data)
    payload = data[_AM_HEADER.size :]
    if len(payload) > mtu:
        raise TooLong(len(payload), mtu)
    if length != len(payload):
        raise LengthMismatch(length, len(payload))
    return AmPacket(dest=dest, src=src, group=group, am_type=am_type, payload=payload)


def parse_frame(raw: bytes, mtu: int = DEFAULT_MTU) -> Frame:
    """Decode one un-escaped frame (body and CRC, without the sync bytes).

    Raises a FrameError subclass that names the fault.
    """
    if len(raw) < _MIN_FRAME:
        raise TooShort(len(raw), _MIN_FRAME)
    body = raw[:-_CRC_LEN]
    got = raw[-2] | (raw[-1] << 8)
    expected = crc16(body)
    if got != expected:
        raise BadCrc(expected=expected, got=got)
    protocol = body[0]
    if protocol == P_ACK:
        if len(body) != 2:
            raise LengthMismatch(0, len(body) - 2)
        return AckFrame(seq=body[1])
    if protocol == P_PACKET_ACK:
        if len(body) < 3:
            raise TooShort(len(raw), 3 + _CRC_LEN)
        if body[2] != DISPATCH_AM:
            raise UnknownDispatch(body[2])
        return HostFrame(seq=body[1], packet=parse_am(body[3:], mtu))
    if protocol == P_PACKET_NO_ACK:
        if body[1] != DISPATCH_AM:
            raise UnknownDispatch(body[1])
        return MoteFrame(packet=parse_am(body[2:], mtu))
    raise UnknownProtocol(protocol)


def max_wire_length(mtu: int) -> int:
    """The longest escaped frame between two syncs for this MTU (every byte escaped)."""
    body = 3 + _AM_HEADER.size + mtu + _CRC_LEN
    return 2 * body


@dataclass
class DecoderStats:
    """What the decoder has seen: frames decoded and everything it dropped, by reason."""

    frames: int = 0
    bytes_in: int = 0
    bytes_dropped: int = 0
    resyncs: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def count_drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1


class FrameDecoder:
    """Streaming decoder: feed it bytes as they arrive, get whole frames back.

    It never raises. Bytes before the first sync are discarded (a resync), malformed frames are
    dropped and counted by reason, and a frame that grows past the longest legal length is
    dropped at once, so the buffer stays capped whatever arrives.
    """

    def __init__(
        self,
        mtu: int = DEFAULT_MTU,
        on_error: Callable[[FrameError, bytes], None] | None = None,
    ) -> None:
        self.mtu = mtu
        self.stats = DecoderStats()
        self._on_error = on_error
        self._cap = max_wire_length(mtu)
        self._buf = bytearray()
        self._synced = False
        self._overflow = False
        self._skipped = 0
        """Bytes discarded while waiting for a sync: a resync once the sync comes."""

    def reset(self) -> None:
        """Forget any partial frame (after a reconnect, say); the counters are kept."""
        self._buf.clear()
        self._synced = False
        self._overflow = False
        self._skipped = 0

    def feed(self, data: bytes) -> list[Frame]:
        self.stats.bytes_in += len(data)
        frames: list[Frame] = []
        start = 0
        n = len(data)
        while start < n:
            pos = data.find(SYNC, start)
            if pos < 0:
                self._accumulate(data[start:])
                break
            self._accumulate(data[start:pos])
            self._close_frame(frames)
            start = pos + 1
        return frames

    def _accumulate(self, chunk: bytes) -> None:
        if not chunk:
            return
        if not self._synced:
            self.stats.bytes_dropped += len(chunk)
            self._skipped += len(chunk)
            return
        if self._overflow:
            self.stats.bytes_dropped += len(chunk)
            return
        self._buf += chunk
        if len(self._buf) > self._cap:
            self.stats.bytes_dropped += len(self._buf)
            self._report(TooLong(len(self._buf), self.mtu), bytes(self._buf))
            self._buf.clear()
            self._overflow = True

    def _close_frame(self, frames: list[Frame]) -> None:
        """A sync byte arrived: whatever sits in the buffer is one frame."""
        if not self._synced:
            if self._skipped:
                self.stats.resyncs += 1
                self._skipped = 0
            self._synced = True
            return
        if self._overflow:
            self._overflow = False
            self.stats.resyncs += 1
            return
        if not self._buf:
            return
        raw = bytes(self._buf)
        self._buf.clear()
        try:
            frame = parse_frame(unescape(raw), self.mtu)
        except FrameError as err:
            self.stats.bytes_dropped += len(raw)
            self._report(err, raw)
            return
        self.stats.frames += 1
        frames.append(frame)

    def _report(self, err: FrameError, raw: bytes) -> None:
        self.stats.count_drop(err.reason)
        if self._on_error is not None:
            try:
                self._on_error(err, raw)
            except Exception:  # noqa: BLE001 - a faulty observer must not stall the reader
                self.stats.count_drop("observer_error")
