"""The ten SNAP protocol messages (``docs/protocol.md`` section 5) as typed values.

Each message is a frozen dataclass that encodes its own payload (``to_payload``) and decodes it
(``from_payload``); ``decode_message`` dispatches on the AM type. No I/O here.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Self

from snapd.wire.frames import DEFAULT_GROUP, AmPacket

FW_VERSION = 1
"""The protocol version of ``docs/protocol.md``; sensors of this version are measured on
their home channel only."""
FW_VERSION_CHANNELS = 2
"""Version 2 (docs/protocol.md section 7): a node that can be sent to another channel and comes
home by itself; its ANNOUNCE carries its home channel."""
FW_VERSIONS = (FW_VERSION, FW_VERSION_CHANNELS)
CHANNEL_QUIET_S = 30.0
"""Version 2: a node away from home that heard nothing of its network this long goes home."""
CHANNEL_LEASE_S = 600.0
"""Version 2: a node goes home at the latest this long after the CONFIGURE that named its channel."""
RELAY_SWITCH_MS = 250
"""Version 2: the relay retunes this long after it took the order from its serial port."""


class AmType(IntEnum):
    DISCOVER = 0x60
    ANNOUNCE = 0x61
    CONFIGURE = 0x62
    SET_ACTIVE = 0x63
    SET_PASSIVE = 0x64
    POLL = 0x65
    POLL_REPLY = 0x66
    RSSI_REPORT = 0x67
    ACTIVE_DONE = 0x68
    ACK = 0x69


class RssiKind(IntEnum):
    ADC = 0
    """Raw CC1000 ADC reading, 10-bit; a higher value is a weaker signal."""
    DBM = 1


class AckStatus(IntEnum):
    OK = 0
    BUSY = 1
    BAD_ARGUMENTS = 2
    UNKNOWN_ROUND = 3


ANNOUNCE_FLAG_RELAY = 0x01


class MessageError(ValueError):
    """A payload that does not decode as the message its AM type names."""


class PayloadLengthError(MessageError):
    def __init__(self, name: str, expected: str, got: int) -> None:
        super().__init__(f"{name}: payload of {got} bytes, expected {expected}")
        self.name = name
        self.expected = expected
        self.got = got


class UnknownAmType(MessageError):
    def __init__(self, am_type: int) -> None:
        super().__init__(f"unknown AM type 0x{am_type:02x}")
        self.am_type = am_type


class _Fixed:
    """Shared code of the messages whose payload is one fixed struct."""

    AM_TYPE: ClassVar[AmType]
    _STRUCT: ClassVar[struct.Struct]

    def _fields(self) -> tuple[int, ...]:
        raise NotImplementedError

    def to_payload(self) -> bytes:
        try:
            return self._STRUCT.pack(*self._fields())
        except struct.error as err:
            raise MessageError(f"{self.AM_TYPE.name}: a field is out of range in {self!r}: {err}") from err

    @classmethod
    def from_payload(cls, payload: bytes) -> Self:
        if len(payload) != cls._STRUCT.size:
            raise PayloadLengthError(cls.AM_TYPE.name, str(cls._STRUCT.size), len(payload))
        return cls(*cls._STRUCT.unpack(payload))


@dataclass(frozen=True, slots=True)
class Discover(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.DISCOVER
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HH")
    nonce: int
    backoff_ms: int

    def _fields(self) -> tuple[int, ...]:
        return (self.nonce, self.backoff_ms)


@dataclass(frozen=True, slots=True)
class Announce(_Fixed):
    """8 bytes in version 1; version 2 appends ``home_channel`` (9 bytes, docs/protocol.md 7.1)."""

    AM_TYPE: ClassVar[AmType] = AmType.ANNOUNCE
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HBBHBB")
    _STRUCT_V2: ClassVar[struct.Struct] = struct.Struct(">HBBHBBB")
    nonce: int
    fw_version: int
    rssi_kind: int
    battery_mv: int
    tx_power: int
    flags: int
    home_channel: int | None = None
    """The channel the node powers up on and returns to (1..255); None in a version 1 ANNOUNCE."""

    def _fields(self) -> tuple[int, ...]:
        head = (self.nonce, self.fw_version, self.rssi_kind, self.battery_mv, self.tx_power, self.flags)
        return head if self.home_channel is None else (*head, self.home_channel)

    def to_payload(self) -> bytes:
        if self.home_channel is None:
            return _Fixed.to_payload(self)
        if self.home_channel == 0:
            raise MessageError(f"ANNOUNCE: home_channel 0 is not a channel in {self!r}")
        try:
            return self._STRUCT_V2.pack(*self._fields())
        except struct.error as err:
            raise MessageError(f"ANNOUNCE: a field is out of range in {self!r}: {err}") from err

    @classmethod
    def from_payload(cls, payload: bytes) -> Self:
        if len(payload) == cls._STRUCT_V2.size:
            announce = cls(*cls._STRUCT_V2.unpack(payload))
            if announce.home_channel == 0:
                raise MessageError("ANNOUNCE: home_channel 0 is not a channel")
            return announce
        if len(payload) != cls._STRUCT.size:
            raise PayloadLengthError(
                cls.AM_TYPE.name, f"{cls._STRUCT.size} or {cls._STRUCT_V2.size}", len(payload)
            )
        return cls(*cls._STRUCT.unpack(payload))

    @property
    def is_relay(self) -> bool:
        return bool(self.flags & ANNOUNCE_FLAG_RELAY)

    @property
    def channels(self) -> bool:
        """This node can be sent to another channel (version 2 with a home channel)."""
        return self.fw_version == FW_VERSION_CHANNELS and self.home_channel is not None


@dataclass(frozen=True, slots=True)
class Configure(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.CONFIGURE
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">BBHH")
    tx_power: int
    channel: int
    poll_interval_ms: int
    reply_timeout_ms: int

    def _fields(self) -> tuple[int, ...]:
        return (self.tx_power, self.channel, self.poll_interval_ms, self.reply_timeout_ms)


@dataclass(frozen=True, slots=True)
class SetActive(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.SET_ACTIVE
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HHHHB")
    round: int
    polls: int
    first: int
    last: int
    give_up: int

    def _fields(self) -> tuple[int, ...]:
        return (self.round, self.polls, self.first, self.last, self.give_up)


@dataclass(frozen=True, slots=True)
class SetPassive(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.SET_PASSIVE
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">H")
    round: int

    def _fields(self) -> tuple[int, ...]:
        return (self.round,)


@dataclass(frozen=True, slots=True)
class Poll(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.POLL
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HH")
    round: int
    seq: int

    def _fields(self) -> tuple[int, ...]:
        return (self.round, self.seq)


@dataclass(frozen=True, slots=True)
class PollReply(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.POLL_REPLY
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HHh")
    round: int
    seq: int
    rssi_of_poll: int

    def _fields(self) -> tuple[int, ...]:
        return (self.round, self.seq, self.rssi_of_poll)


@dataclass(frozen=True, slots=True)
class Exchange:
    """One poll and its reply: both directions of the link between the active and the peer."""

    peer: int
    seq: int
    rssi_at_active: int
    """RSSI at which the active sensor heard the reply (peer -> active)."""
    rssi_at_peer: int
    """RSSI at which the peer heard the poll (active -> peer)."""


_REPORT_HEAD = struct.Struct(">HBB")
_REPORT_ENTRY = struct.Struct(">HHhh")
MAX_EXCHANGES_PER_REPORT = 3


@dataclass(frozen=True, slots=True)
class RssiReport:
    AM_TYPE: ClassVar[AmType] = AmType.RSSI_REPORT
    round: int
    report_seq: int
    exchanges: tuple[Exchange, ...]

    def to_payload(self) -> bytes:
        if not 1 <= len(self.exchanges) <= MAX_EXCHANGES_PER_REPORT:
            raise MessageError(f"RSSI_REPORT carries 1..3 exchanges, not {len(self.exchanges)}")
        try:
            head = _REPORT_HEAD.pack(self.round, self.report_seq, len(self.exchanges))
            body = b"".join(
                _REPORT_ENTRY.pack(e.peer, e.seq, e.rssi_at_active, e.rssi_at_peer) for e in self.exchanges
            )
        except struct.error as err:
            raise MessageError(f"RSSI_REPORT: a field is out of range in {self!r}: {err}") from err
        return head + body

    @classmethod
    def from_payload(cls, payload: bytes) -> Self:
        name = cls.AM_TYPE.name
        if len(payload) < _REPORT_HEAD.size:
            raise PayloadLengthError(
                name, f"{_REPORT_HEAD.size} + count x {_REPORT_ENTRY.size}", len(payload)
            )
        round_id, report_seq, count = _REPORT_HEAD.unpack_from(payload)
        if not 1 <= count <= MAX_EXCHANGES_PER_REPORT:
            raise MessageError(f"{name}: count {count} outside 1..{MAX_EXCHANGES_PER_REPORT}")
        expected = _REPORT_HEAD.size + count * _REPORT_ENTRY.size
        if len(payload) != expected:
            raise PayloadLengthError(name, f"{expected} (count {count})", len(payload))
        exchanges = tuple(
            Exchange(*_REPORT_ENTRY.unpack_from(payload, _REPORT_HEAD.size + k * _REPORT_ENTRY.size))
            for k in range(count)
        )
        return cls(round=round_id, report_seq=report_seq, exchanges=exchanges)


@dataclass(frozen=True, slots=True)
class ActiveDone(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.ACTIVE_DONE
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">HHHH")
    round: int
    polls_sent: int
    replies: int
    reports: int

    def _fields(self) -> tuple[int, ...]:
        return (self.round, self.polls_sent, self.replies, self.reports)


@dataclass(frozen=True, slots=True)
class Ack(_Fixed):
    AM_TYPE: ClassVar[AmType] = AmType.ACK
    _STRUCT: ClassVar[struct.Struct] = struct.Struct(">BHB")
    acked_type: int
    round: int
    status: int

    def _fields(self) -> tuple[int, ...]:
        return (self.acked_type, self.round, self.status)


Message = (
    Discover
    | Announce
    | Configure
    | SetActive
    | SetPassive
    | Poll
    | PollReply
    | RssiReport
    | ActiveDone
    | Ack
)

MESSAGE_TYPES: dict[int, type[Message]] = {
    cls.AM_TYPE: cls
    for cls in (
        Discover,
        Announce,
        Configure,
        SetActive,
        SetPassive,
        Poll,
        PollReply,
        RssiReport,
        ActiveDone,
        Ack,
    )
}


def decode_message(am_type: int, payload: bytes) -> Message:
    """The message of this AM type; raises UnknownAmType or a MessageError naming the message."""
    cls = MESSAGE_TYPES.get(am_type)
    if cls is None:
        raise UnknownAmType(am_type)
    return cls.from_payload(payload)


def to_packet(message: Message, *, dest: int, src: int, group: int = DEFAULT_GROUP) -> AmPacket:
    return AmPacket(dest=dest, src=src, group=group, am_type=message.AM_TYPE, payload=message.to_payload())


def from_packet(packet: AmPacket) -> Message:
    return decode_message(packet.am_type, packet.payload)
