"""snapd's domain types: samples, rounds, nodes, positions, anchors and events.

Every layer speaks these (the round engine, the store, the daemon, the HTTP layer); they are plain
data: no pydantic, no aiohttp, no SQLite. The HTTP layer's view of the daemon is the ``Service``
protocol in ``snapd.http.service``.

Errors: a ``Service`` method raises ``UnknownRound`` (-> 404), ``Conflict`` (-> 409) or ``InvalidRequest``
(-> 422) with a message fit for the user; another ``SnapdError`` (a full disk: ``StoreError``) is
the daemon's own trouble (-> 503 with its message); anything else is a bug (-> a logged 500).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from typing import Any, Literal, Protocol

from snapd.errors import SnapdError


@dataclass(frozen=True, slots=True)
class Sample:
    """One RSSI sample: ``rx`` measured ``rssi`` of a frame that ``tx`` transmitted."""

    tx: int
    rx: int
    rssi: float
    kind: str = "dbm"
    round: int | None = None
    seq: int | None = None
    t: float | None = None
    battery_mv: int | None = None
    tx_power: int | None = None
    channel: int | None = None
    """The radio channel it was measured on (a label, never 0; docs/protocol.md section 10.4);
    None when not recorded (one channel)."""
    active: int | None = None  # the sensor whose sweep measured it (tx or rx); None if unknown


SampleKey = tuple[int | None, int | None, int | float | None, int, int, int]


def sample_key(sample: Sample) -> SampleKey | None:  # or any object with Sample's fields
    """The one identity of a sample: two samples with the same key are one delivered twice.

    The key is (round, channel, active, tx, rx, seq): an exchange is identified on the wire by
    its round, channel, active sensor, peer and poll's seq, and gives two samples, one per direction. A
    sample without ``active`` (a file without that column) uses its time ``t`` in its place: seq
    numbers one sweep's polls, and the link A->B is measured in A's sweep and again in B's with the
    same seq numbers, at other times. A sample without ``seq`` has no identity (None): it is never
    a repeat.

    The round engine drops repeated exchanges with it, the store's unique key on (round,
    channel, active, tx, rx, seq) guarantees it, and the estimator applies it to what it is handed
    (``estimator.model.repeat_key``), so concatenated exports do not count a sample twice.
    """
    seq = getattr(sample, "seq", None)
    if seq is None:
        return None
    active = getattr(sample, "active", None)
    sweep = active if active is not None else getattr(sample, "t", None)
    channel = getattr(sample, "channel", None) or None  # the store's 0 is no channel
    return (getattr(sample, "round", None), channel, sweep, int(sample.tx), int(sample.rx), int(seq))


def dedupe(samples: Iterable[Sample]) -> tuple[list[Sample], int]:
    """The samples without repeats (``sample_key``), first occurrence kept, and how many were dropped."""
    seen: set[SampleKey] = set()
    kept: list[Sample] = []
    dropped = 0
    for sample in samples:
        key = sample_key(sample)
        if key is not None:
            if key in seen:
                dropped += 1
                continue
            seen.add(key)
        kept.append(sample)
    return kept, dropped


@dataclass(frozen=True, slots=True)
class SampleColumns:
    """Samples as columns: entry k of every field is sample k's (``Sample``'s fields, None where
    unknown), in their order. What the measurements CSV reader hands the batch solve
    (``Measurements.from_columns``) without one ``Sample`` object per row: a file of 10,000
    sensors has some 285,000."""

    tx: Sequence[int]
    rx: Sequence[int]
    rssi: Sequence[float]
    kind: Sequence[str]
    round: Sequence[int | None]
    seq: Sequence[int | None]
    t: Sequence[float | None]
    battery_mv: Sequence[int | None]
    tx_power: Sequence[int | None]
    channel: Sequence[int | None]
    active: Sequence[int | None]

    def __len__(self) -> int:
        return len(self.rssi)

    def sample(self, k: int) -> Sample:
        """Sample k (from 0) as an object."""
        return Sample(
            self.tx[k],
            self.rx[k],
            self.rssi[k],
            self.kind[k],
            self.round[k],
            self.seq[k],
            self.t[k],
            self.battery_mv[k],
            self.tx_power[k],
            self.channel[k],
            self.active[k],
        )

    def samples(self) -> list[Sample]:
        return [self.sample(k) for k in range(len(self))]

    def sensors(self) -> set[int]:
        """The ids of every sensor with a sample (as tx or rx)."""
        return {*self.tx, *self.rx}

    @classmethod
    def from_samples(cls, samples: Iterable[Sample]) -> SampleColumns:
        rows = samples if isinstance(samples, Sequence) else list(samples)
        return cls(
            [s.tx for s in rows],
            [s.rx for s in rows],
            [s.rssi for s in rows],
            [s.kind for s in rows],
            [s.round for s in rows],
            [s.seq for s in rows],
            [s.t for s in rows],
            [s.battery_mv for s in rows],
            [s.tx_power for s in rows],
            [s.channel for s in rows],
            [s.active for s in rows],
        )


ROUNDS_PAGE_DEFAULT = 100
"""Rounds per page of ``GET /api/v1/rounds`` when the client names no ``limit``."""
ROUNDS_PAGE_MAX = 1000
"""The largest page of rounds a client may ask for."""

Cov2 = tuple[tuple[float, float], tuple[float, float]]
"""A 2x2 covariance in m^2, row-major: ((xx, xy), (yx, yy))."""

ZERO_COV: Cov2 = ((0.0, 0.0), (0.0, 0.0))


class ServiceError(SnapdError):
    """A request the service refuses; the message says why (the HTTP ``detail``)."""


class UnknownRound(ServiceError):
    """No round with that id (HTTP 404)."""


class Conflict(ServiceError):
    """The request clashes with the daemon's state: a round already runs, the link is down (409)."""


class InvalidRequest(ServiceError):
    """Well-formed but unacceptable values, e.g. a calibration with a = 0 (HTTP 422)."""


class RoundState(enum.StrEnum):
    """A round's lifecycle (README, Running); the last three are final."""

    PENDING = "pending"  # accepted, waiting for discovery or for the link
    RUNNING = "running"  # sensors are being made active in turn
    COMPLETE = "complete"  # every sensor had its turn and the final positions are published
    STOPPED = "stopped"  # stopped on request (SET_PASSIVE sent)
    FAILED = "failed"  # link lost for good, fewer than three sensors, or the daemon restarted

    @property
    def final(self) -> bool:
        return self in (RoundState.COMPLETE, RoundState.STOPPED, RoundState.FAILED)


class NodeFlag(enum.StrEnum):
    """How far to trust a sensor's position (the positions JSON's ``flags``)."""

    NO_LINKS = "no_links"  # no measurement involves it
    TOO_FEW_LINKS = "too_few_links"  # fewer than three neighbours (or not yet localized)
    DISCONNECTED = "disconnected"  # outside the frame's (or the anchors') connected part
    NOT_RIGID = "not_rigid"  # the links leave it free to move (a flexible part)
    FLIP_AMBIGUOUS = "flip_ambiguous"  # its mirror image across its neighbours fits about as well
    OUTLIER = "outlier"  # its links' residuals fail a chi-square test
    BIASED = "biased"  # its transmit, receive or total offset is significant (3 dB or more)
    MOVING = "moving"  # declared moving (the recursive estimator)

    @property
    def localizable(self) -> bool:
        """False for the flags that say the data cannot fix the position uniquely."""
        return self not in (
            NodeFlag.NO_LINKS,
            NodeFlag.TOO_FEW_LINKS,
            NodeFlag.DISCONNECTED,
            NodeFlag.NOT_RIGID,
            NodeFlag.FLIP_AMBIGUOUS,
        )


class CalibrationSource(enum.StrEnum):
    """Where the calibration in use came from (health, the first log line, positions)."""

    HANDED = "handed"  # a calibration TOML handed over: --calibration FILE or [estimator] calibration
    STORED = "stored"  # PUT /api/v1/calibration, kept in the state directory
    SCENARIO = "scenario"  # the simulated scenario's own (sim://NAME)
    DEFAULT = "default"  # the built-in model (a = -23, c = -37.7 dBm, sigma 3.9 dB)
    REFINED = "refined"  # fitted by the estimator itself (self-calibration: [estimator] calibrate)


@dataclass(frozen=True, slots=True)
class CalibrationOrigin:
    """The calibration in use: ``source``, and ``name`` (the file's path when handed, the
    scenario's name for a scenario's; None for the others)."""

    source: CalibrationSource = CalibrationSource.DEFAULT
    name: str | None = None

    def __str__(self) -> str:
        return self.source.value if self.name is None else f"{self.source.value} ({self.name})"


@dataclass(frozen=True, slots=True)
class Health:
    status: Literal["ok"] = "ok"
    link: Literal["up", "down"] = "down"
    serial: str = ""  # the serial URL in use ("sim://paper-exp1" for the embedded network)
    round: int | None = None  # the round running now, if any
    nodes: int = 0  # sensors known
    uptime_s: float = 0.0
    version: str = ""
    calibration: CalibrationOrigin = field(default_factory=CalibrationOrigin)
    link_reason: str | None = None  # why the link is down (None while up), e.g. "cannot open: ..."


NodeState = Literal["idle", "active", "passive", "failed", "unsupported"]
"""A sensor's state: ``active`` (its turn in the running round), ``passive`` (in the running
round, not its turn), ``failed`` (did not complete its turn in the running or the last round),
``idle`` (no round runs), ``unsupported`` (announces another protocol version: left out)."""


@dataclass(frozen=True, slots=True)
class NodeInfo:
    """A known sensor, as last announced."""

    id: int
    last_seen: datetime | None = None  # UTC
    battery_mv: int | None = None
    rssi_kind: Literal["dbm", "adc"] = "dbm"
    tx_power: int | None = None
    state: NodeState = "idle"
    fw_version: int | None = None
    relay: bool = False
    warning: str | None = None  # e.g. "protocol version 2 is not supported: left out of rounds"


@dataclass(frozen=True, slots=True)
class Ellipse:
    """A 95 % confidence ellipse: semi-axes in metres, the major axis's angle from +x in degrees."""

    major_m: float
    minor_m: float
    angle_deg: float


@dataclass(frozen=True, slots=True)
class NodeOffsets:
    """A sensor's estimated radio offsets in dB, each with its std (None: not computed).

    ``total_db`` is transmit + receive: how much hotter than the calibration a link through this
    sensor reads. ``tx_db`` (its frames read hotter by others) and ``rx_db`` (it reads others
    hotter) apart only when the solve kept the two directions of each link separate; pooled
    directions determine only their sum.
    """

    total_db: float
    total_std_db: float | None = None
    tx_db: float | None = None
    rx_db: float | None = None
    tx_std_db: float | None = None
    rx_std_db: float | None = None


@dataclass(frozen=True, slots=True)
class MirrorPlace:
    """A sensor's second place when the data do not fix the relative frame's reflection.

    The whole layout may be the mirror image across the x axis: then the sensor is at ``x, y``
    (its ``NodePosition``) with probability ``1 - p``, or here, with probability ``p`` (the
    frame's ``reflection_p``), ``cov`` its covariance at this place (the mirrored one). Its 95 %
    region is the union of the two ellipses.
    """

    x: float
    y: float
    cov: Cov2
    p: float
    ellipse: Ellipse | None = None


@dataclass(frozen=True, slots=True)
class NodePosition:
    """One sensor's estimate; what the estimator computed beyond x, y, cov is None when it did not.

    ``reasons`` pairs each of ``flags`` with why it was raised, in words for people (the page's
    tooltips): ``(("biased", "transmits and receives 6.1 dB hot (std 1.2 dB)"),)``. ``mirror`` is its
    second place when the frame's reflection is uncertain (flag ``flip_ambiguous``; it stays
    localizable: it is at one of two known places).
    """

    id: int
    x: float
    y: float
    cov: Cov2 = ZERO_COV
    localizable: bool = True
    flags: tuple[str, ...] = ()
    reasons: tuple[tuple[str, str], ...] = ()
    links: int | None = None  # distinct neighbours measured
    ellipse: Ellipse | None = None
    crb_m: float | None = None  # the Cramer-Rao bound on its position error (m)
    offsets: NodeOffsets | None = None
    residual_rms: float | None = None  # RMS of its links' whitened residuals
    mirror: MirrorPlace | None = None


@dataclass(frozen=True, slots=True)
class Positions:
    """The positions JSON (docs/formats.md) plus the round it belongs to.

    ``reflection_p``: the probability that the whole relative layout is the mirror image of the
    truth. ``scale_known`` is False when nothing fixed the scale (the default calibration and no
    anchors): the layout's shape holds, its size in metres does not. ``calibration`` and
    ``calibration_origin``: the calibration the solve used and where it came from. ``info``: the
    solve's details (method, cost, iterations, ...). The mappings are never mutated.
    """

    nodes: tuple[NodePosition, ...] = ()
    frame: Literal["relative", "absolute"] = "relative"
    stage: Literal["none", "streaming", "final"] = "none"  # "none": nothing estimated yet
    round: int | None = None
    updated_at: datetime | None = None
    reflection_p: float | None = None
    scale_known: bool = True
    calibration: Mapping[str, Any] | None = None  # its values, as GET /api/v1/calibration gives them
    calibration_origin: CalibrationOrigin | None = None  # where that calibration came from
    info: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class RoundRequest:
    """The body of ``POST /api/v1/rounds``; ``None`` means the configured default."""

    polls: int | None = None
    continuous: bool = False
    give_up: int | None = None
    channels: tuple[int, ...] | None = None
    """The radio channels to measure on, in order (docs/protocol.md section 10.2)."""


@dataclass(frozen=True, slots=True)
class RoundProgress:
    nodes_total: int = 0  # sensors taking part in this round
    nodes_done: int = 0  # sensors whose turn is over (finished or failed)
    active: int | None = None  # the sensor active now
    samples: int = 0  # samples stored for this round (duplicates not counted)
    reports_lost: int = 0  # RSSI_REPORTs known lost (report_seq gaps and ACTIVE_DONE totals)
    failed_nodes: tuple[int, ...] = ()  # sensors that never completed their turn (on any channel)
    channel: int | None = None  # the channel of the pass under way (None: not known)
    silent: tuple[tuple[int, tuple[int, ...]], ...] = ()  # (channel, sensors silent on it)


@dataclass(frozen=True, slots=True)
class Round:
    id: int  # the daemon's round number (1, 2, ...; never reused)
    state: RoundState
    wire_id: int = 0  # the 16-bit id of its first pass on the wire (docs/protocol.md sections 7 and 10.3)
    reason: str | None = None  # why it failed or stopped
    progress: RoundProgress = field(default_factory=RoundProgress)
    polls: int = 0
    give_up: int = 0
    tx_power: int | None = None
    continuous: bool = False
    started_at: datetime | None = None
    ended_at: datetime | None = None
    channels: tuple[int, ...] = ()  # the channels of its passes, in order (empty: one, where it was)


@dataclass(frozen=True, slots=True)
class Anchor:
    id: int
    x: float
    y: float


@dataclass(frozen=True, slots=True)
class MeasurementsPage:
    """One page of a round's samples, in storage order; ``next`` is the cursor of the next page."""

    round: int
    total: int
    samples: Sequence[Sample]
    next: str | None


@dataclass(frozen=True, slots=True)
class RoundsPage:
    """One page of the stored rounds, newest first; ``next`` is the cursor of the next (older) page."""

    rounds: Sequence[Round]
    total: int  # rounds stored
    next: str | None


@dataclass(frozen=True, slots=True)
class LinkStatus:
    state: Literal["up", "down"]
    reason: str = ""


ResetReason = Literal["restarted", "too_old", "unknown_id"]


@dataclass(frozen=True, slots=True)
class StreamReset:
    """The ``reset`` event: the events after the id a client resumes from cannot be replayed
    (the daemon restarted, or they are older than the replay buffer): re-fetch the state."""

    reason: ResetReason
    detail: str


EventData = Round | Positions | NodeInfo | LinkStatus | StreamReset


@dataclass(frozen=True, slots=True)
class Event:
    """One server-sent event: ``kind`` is its SSE ``event:`` name, ``id`` its SSE ``id:`` (set by
    ``EventHub.publish``: ``"<boot>-<n>"``, see ``snapd.daemon.events``)."""

    kind: Literal["round", "positions", "link", "node", "reset"]
    data: EventData
    id: str = ""


class EventStream(Protocol):
    """One subscriber's events, in order: first those replayed after the id it resumed from (or
    one ``reset`` event), then every event published while it is subscribed. It ends (raises
    ``StopAsyncIteration``) if it falls too far behind: the client resumes by reconnecting."""

    @property
    def start_id(self) -> str:
        """The id of the last event published before it subscribed (``"<boot>-0"`` before any)."""
        ...

    @property
    def replayed(self) -> int:
        """How many events it replays (or 1 for a reset) before the live ones."""
        ...

    def __aiter__(self) -> EventStream: ...

    async def __anext__(self) -> Event: ...
