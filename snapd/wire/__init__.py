"""The wire: TinyOS 2.x serial frames (``frames``), the ten SNAP messages (``messages``), the
serial transport (``transport``), the stop-and-wait link (``link``), the relay client (``relay``),
the TinyOS SerialForwarder protocol (``sf``) and its server (``forwarder``)
and raw captures (``capture``)."""

from snapd.wire import frames, messages
from snapd.wire.capture import CaptureWriter, Replay, replay
from snapd.wire.forwarder import SerialForwarder
from snapd.wire.frames import (
    BROADCAST,
    SNAP_ADDRESS,
    AckFrame,
    AmPacket,
    FrameDecoder,
    FrameError,
    HostFrame,
    MoteFrame,
    encode_frame,
)
from snapd.wire.link import LinkDown, LinkError, LinkEvent, LinkState, NotAcknowledged, SerialLink
from snapd.wire.messages import (
    CHANNEL_LEASE_S,
    FW_VERSION,
    FW_VERSION_CHANNELS,
    AckStatus,
    ActiveDone,
    Announce,
    Configure,
    Message,
    RssiKind,
    RssiReport,
    SetActive,
)
from snapd.wire.relay import AnswerTimeout, RelayClient
from snapd.wire.transport import parse_serial_url

__all__ = [
    "BROADCAST",
    "CHANNEL_LEASE_S",
    "FW_VERSION",
    "FW_VERSION_CHANNELS",
    "SNAP_ADDRESS",
    "AckFrame",
    "AckStatus",
    "ActiveDone",
    "AmPacket",
    "Announce",
    "AnswerTimeout",
    "CaptureWriter",
    "Configure",
    "FrameDecoder",
    "FrameError",
    "HostFrame",
    "LinkDown",
    "LinkError",
    "LinkEvent",
    "LinkState",
    "Message",
    "MoteFrame",
    "NotAcknowledged",
    "RelayClient",
    "Replay",
    "RssiKind",
    "RssiReport",
    "SerialForwarder",
    "SerialLink",
    "SetActive",
    "encode_frame",
    "frames",
    "messages",
    "parse_serial_url",
    "replay",
]
