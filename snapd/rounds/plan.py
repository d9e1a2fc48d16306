"""What a round is made of, with no I/O: its settings, plan, phases and outcome, the relay and
link protocols it runs against, and the wire arithmetic (round ids, ACTIVE_DONE deadlines,
report_seq unwrapping). ``snapd.rounds.engine`` is the engine that runs it.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

from snapd.domain import RoundProgress, RoundState, Sample
from snapd.wire import (
    FW_VERSION,
    AckStatus,
    Announce,
    Configure,
    LinkEvent,
    LinkState,
    Message,
    RssiKind,
    SetActive,
)

MAX_WIRE_ROUND = 65535


class Phase(StrEnum):
    """Where a round is: the first two are ``pending`` on the API, ``rotating`` is ``running``."""

    DISCOVERING = "discovering"
    CONFIGURING = "configuring"
    ROTATING = "rotating"
    ENDED = "ended"


class FailReason(StrEnum):
    """Why a round failed (``Round.reason``)."""

    LINK_LOST = "link_lost"
    TOO_FEW_SENSORS = "too_few_sensors"
    RESTARTED = "restarted"


def pass_wire_id(first: int, k: int) -> int:
    """The wire id of a round's pass ``k`` (0-based) when its first pass has ``first``: the next
    ids of the same counter, wrapping 65535 -> 1."""
    return (first - 1 + k) % MAX_WIRE_ROUND + 1


def wire_round_id(number: int) -> int:
    """The wire id of the n-th round (n >= 1): ((n - 1) mod 65535) + 1, never 0 (docs/protocol.md 7)."""
    if number < 1:
        raise ValueError(f"round numbers start at 1, not {number}")
    return (number - 1) % MAX_WIRE_ROUND + 1


@dataclass(frozen=True, slots=True)
class KnownNode:
    """A sensor as its last ANNOUNCE described it; ``eligible``: it speaks protocol version 1, or
    version 2 with its home channel (docs/protocol.md section 10)."""

    id: int
    announce: Announce
    last_seen: float
    """Seconds since the epoch."""

    @property
    def eligible(self) -> bool:
        return self.announce.fw_version == FW_VERSION or self.announce.channels

    @property
    def channels(self) -> bool:
        """It can be sent to another channel and comes home by itself (version 2)."""
        return self.announce.channels

    @property
    def home_channel(self) -> int | None:
        return self.announce.home_channel

    @property
    def rssi_kind(self) -> str:
        """``dbm`` or ``adc``, the unit of ``domain.Sample.kind``."""
        return "adc" if self.announce.rssi_kind == RssiKind.ADC else "dbm"


class RelayOps(Protocol):
    """The relay operations a round needs (``snapd.wire.relay.RelayClient`` has them all)."""

    def subscribe(self, callback: Callable[[int, Message], None]) -> Callable[[], None]: ...

    async def discover(
        self, *, window_s: float = ..., backoff_ms: int = ..., dest: int = ...
    ) -> dict[int, Announce]: ...

    async def configure(
        self,
        config: Configure,
        *,
        dest: int = ...,
        window_s: float | None = ...,
        expected: Collection[int] | None = ...,
    ) -> dict[int, AckStatus]: ...

    async def set_active(
        self, node: int, command: SetActive, *, timeout_s: float | None = ...
    ) -> AckStatus: ...

    async def set_passive(
        self,
        round_id: int = ...,
        *,
        dest: int = ...,
        timeout_s: float | None = ...,
        expected: Collection[int] | None = ...,
    ) -> dict[int, AckStatus]: ...


class LinkWatch(Protocol):
    """What a round needs to know of the link (``snapd.wire.link.SerialLink`` has it)."""

    @property
    def state(self) -> LinkState: ...

    async def wait_up(self, timeout_s: float | None = None) -> None: ...

    def on_state(self, callback: Callable[[LinkEvent], None]) -> Callable[[], None]: ...


class RoundObserver(Protocol):
    """The round's owner: persists what the round produces, in the order it is produced."""

    async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
        """New samples of one report from sensor ``active``, never a duplicate; the round
        awaits this, so a commit here comes before anything else happens."""

    def progress(self, number: int, phase: Phase, progress: RoundProgress) -> None:
        """The round's progress changed (called on the event loop; must not block)."""


@dataclass(frozen=True, slots=True)
class RotationSettings:
    """The knobs of a round: wire values in ms (as docs/protocol.md has them), deadlines in seconds."""

    tx_power: int = 0
    """CONFIGURE's tx_power; 0 keeps the power each sensor announced."""
    channel: int = 0
    poll_interval_ms: int = 100
    reply_timeout_ms: int = 50
    discover_window_s: float = 2.0
    discover_backoff_ms: int = 1000
    configure_window_s: float = 0.5
    ack_timeout_s: float = 1.0
    """How long to wait for a node's ACK of SET_ACTIVE, SET_PASSIVE or CONFIGURE."""
    done_margin_s: float = 2.0
    """Added to the computed sweep time before ACTIVE_DONE counts as late."""
    sweep_time_scale: float = 1.0
    """Sensor time per wire millisecond (below 1 when a simulator runs faster than real time)."""
    max_retries: int = 3
    """Resends of the identical SET_ACTIVE before the node is noted failed for this round."""
    max_busy_retries: int = 3
    link_wait_s: float = 30.0
    """How long a round waits for a lost link to come back before it fails with ``link_lost``."""


@dataclass(frozen=True, slots=True)
class RoundOutcome:
    """How a round ended. ``COMPLETE`` here means that every node had its turn: the owner
    publishes the round as complete only after its batch solve."""

    state: RoundState
    reason: str | None
    detail: str | None
    progress: RoundProgress


@dataclass(frozen=True, slots=True)
class RoundPlan:
    """What one round does: SET_ACTIVE's polls and give_up; ``rediscover`` first, or not; the
    channels of its passes (docs/protocol.md section 10.2; empty: one pass where the network is)
    and its first pass's wire round id (None: the one the round number gives)."""

    polls: int = 20
    give_up: int = 5
    rediscover: bool = False
    channels: tuple[int, ...] = ()
    wire_id: int | None = None


def sweep_deadline_s(polls: int, peers: int, settings: RotationSettings) -> float:
    """When ACTIVE_DONE is late: peers x polls x max(poll_interval, reply_timeout), plus the margin."""
    spacing_s = max(settings.poll_interval_ms, settings.reply_timeout_ms) / 1000.0
    return peers * polls * spacing_s * settings.sweep_time_scale + settings.done_margin_s


def unwrap_seq(last: int, seq: int) -> int:
    """The report index nearest ``last`` whose value modulo 256 is ``seq``."""
    delta = (seq - last) % 256
    return last + delta if delta < 128 else last + delta - 256
