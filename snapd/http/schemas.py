"""The HTTP API's pydantic models: what every request carries and every answer holds.

The OpenAPI document is generated from these (``snapd.http.openapi``). Requests forbid unknown
keys; answers are built from the domain dataclasses of ``snapd.domain`` by ``from_domain``.
This module holds the status models (health, nodes, positions, rounds, measurements) and
re-exports the query models (``schema_queries``) and the calibration and anchors models
(``schema_setup``), so that ``schemas.X`` names every model.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, field_validator

from snapd.domain import (
    ROUNDS_PAGE_DEFAULT,
    ROUNDS_PAGE_MAX,
    CalibrationSource,
    MeasurementsPage,
    Positions,
    Round,
    RoundProgress,
    RoundsPage,
)
from snapd.formats import positions_to_dict
from snapd.http.schema_base import (
    BodyModel,
    Flag,
    Frame,
    LinkState,
    NodeState,
    OutModel,
    QueryModel,
    ResetReason,
    RoundState,
    RssiUnit,
    Stage,
    whole_number,
)
from snapd.http.schema_queries import (
    ROUND_ID_MAX,
    DistanceOut,
    DistanceQuery,
    HitOut,
    NearestOut,
    NearestQuery,
    QueryOut,
    RegionQuery,
    WithinQuery,
)
from snapd.http.schema_setup import (
    AnchorIn,
    AnchorOut,
    AnchorsIn,
    AnchorsOut,
    CalibrationIn,
    CalibrationOut,
    ChannelCalibrationIn,
    ChannelCalibrationOut,
    NodeCalibrationIn,
    NodeCalibrationOut,
)

__all__ = [
    "ROUND_ID_MAX",
    "AnchorIn",
    "AnchorOut",
    "AnchorsIn",
    "AnchorsOut",
    "CalibrationIn",
    "CalibrationOriginOut",
    "CalibrationOut",
    "ChannelCalibrationIn",
    "ChannelCalibrationOut",
    "DistanceOut",
    "DistanceQuery",
    "EllipseOut",
    "EmptyIn",
    "ErrorOut",
    "HealthOut",
    "HitOut",
    "LinkOut",
    "MeasurementsOut",
    "MeasurementsQuery",
    "NearestOut",
    "NearestQuery",
    "NodeCalibrationIn",
    "NodeCalibrationOut",
    "NodeOut",
    "NodePositionOut",
    "NodesOut",
    "OffsetsOut",
    "PositionsOut",
    "ProgressOut",
    "QueryOut",
    "RegionQuery",
    "ResetOut",
    "RoundIn",
    "RoundOut",
    "RoundsOut",
    "RoundsQuery",
    "SampleOut",
    "UsedCalibrationOut",
    "WithinQuery",
]


class ErrorOut(OutModel):
    """Every 4xx (and the rare 5xx) answer."""

    error: str = Field(description="a short machine-readable code, e.g. not_found, invalid_request")
    detail: Any = Field(default=None, description="what exactly is wrong (text or a list of problems)")


class EmptyIn(BodyModel):
    """No values (a body is optional)."""


class LinkOut(OutModel):
    """The ``link`` event: the serial link went up or down."""

    state: LinkState
    reason: str


class ResetOut(OutModel):
    """The ``reset`` event: the missed events cannot be replayed; re-fetch the state."""

    reason: ResetReason
    detail: str


class CalibrationOriginOut(OutModel):
    """Where the calibration in use came from: ``source``, and ``name`` (the file's path when
    handed over, the scenario's name for a scenario's, else null)."""

    source: CalibrationSource
    name: str | None


class HealthOut(OutModel):
    status: Literal["ok"]
    link: LinkState
    serial: str
    round: int | None
    nodes: int
    uptime_s: float
    version: str
    calibration: CalibrationOriginOut
    link_reason: str | None = Field(description="why the link is down (null while it is up)")


class NodeOut(OutModel):
    id: int
    last_seen: datetime | None
    battery_mv: int | None
    rssi_kind: RssiUnit
    tx_power: int | None
    state: NodeState
    fw_version: int | None
    relay: bool
    warning: str | None


class NodesOut(OutModel):
    nodes: list[NodeOut]


class EllipseOut(OutModel):
    """The 95 % confidence ellipse."""

    major_m: float = Field(description="semi-major axis, m")
    minor_m: float = Field(description="semi-minor axis, m")
    angle_deg: float = Field(description="the major axis's angle from +x, degrees counter-clockwise")


class OffsetsOut(OutModel):
    """A sensor's estimated radio offsets (dB), each with its std (null: not computed)."""

    total_db: float = Field(
        description="transmit + receive: how much hotter than the calibration its links read"
    )
    total_std_db: float | None
    tx_db: float | None = Field(
        description="its frames read this much hotter (null when directions were pooled)"
    )
    rx_db: float | None = Field(
        description="it reads others this much hotter (null when directions were pooled)"
    )
    tx_std_db: float | None
    rx_std_db: float | None


class MirrorOut(OutModel):
    """A sensor's second place when the data do not fix the relative frame's reflection: where it
    is if the whole layout is the mirror image across the x axis."""

    x: float
    y: float
    cov: list[list[float]] = Field(description="2x2 covariance in m^2 at this place (the mirrored one)")
    p: float = Field(
        description="the probability that the sensor is here rather than at x, y (= reflection_p)"
    )
    ellipse: EllipseOut | None = Field(default=None, description="the 95 % ellipse at this place")


class NodePositionOut(OutModel):
    """One sensor's estimate. Keys after ``flag_reasons`` appear when the estimator computed them."""

    id: int
    x: float
    y: float
    cov: list[list[float]] = Field(description="2x2 covariance in m^2, in the frame of the positions")
    localizable: bool
    flags: list[Flag]
    flag_reasons: dict[str, str] = Field(description="why each flag was raised, in words, with its figures")
    links: int | None = Field(default=None, description="distinct neighbours measured")
    ellipse: EllipseOut | None = None
    crb_m: float | None = Field(default=None, description="the Cramer-Rao bound on its position error, m")
    offset_db: float | None = Field(default=None, description="= offsets.total_db")
    tx_offset_db: float | None = Field(default=None, description="= offsets.tx_db (directions kept separate)")
    rx_offset_db: float | None = Field(default=None, description="= offsets.rx_db (directions kept separate)")
    offsets: OffsetsOut | None = None
    residual_rms: float | None = Field(default=None, description="RMS of its links' whitened residuals")
    mirror: MirrorOut | None = Field(
        default=None,
        description="its second place when the frame's reflection is uncertain (flag flip_ambiguous):"
        " its 95 % region is the union of the two ellipses",
    )


class UsedCalibrationOut(CalibrationOut):
    """The calibration a solve used (its values as GET /api/v1/calibration gives them) and where
    it came from (as in GET /api/v1/health)."""

    source: CalibrationSource
    name: str | None = Field(
        description="the file's path when handed over, the scenario's name for a scenario's;"
        " for a refined one, where its prior came from (e.g. 'handed (site.toml)')"
    )
    a_std: float | None = Field(
        default=None, description="refined only: the std of a (the self-calibration's, prior included)"
    )
    c_std: float | None = Field(
        default=None, description="refined only: the std of c, dB (only with anchors: c is refined then)"
    )


class PositionsOut(OutModel):
    """The positions JSON (docs/formats.md): exactly what ``snapd locate`` writes for the same solve,
    plus ``round``. Built by the one writer, ``snapd.formats.positions.positions_to_dict``."""

    frame: Frame
    stage: Stage
    round: int | None
    updated_at: datetime | None
    scale_known: bool = Field(
        description="false when nothing fixed the scale (the default calibration and no anchors):"
        " the layout's shape holds, its size in metres does not"
    )
    reflection_p: float | None = Field(
        default=None, description="the probability that the relative layout is the mirror image of the truth"
    )
    calibration: UsedCalibrationOut | None = None
    nodes: list[NodePositionOut]
    info: dict[str, Any] = Field(
        description="the solve's details: method, cost, iterations, outlier links, ..."
    )

    @classmethod
    def from_domain(cls, p: Positions) -> PositionsOut:
        return cls.model_validate(positions_to_dict(p))


class RoundIn(BodyModel):
    """The body of POST /api/v1/rounds; omitted values take the configured defaults."""

    polls: Annotated[int, Field(ge=1, le=65535), BeforeValidator(whole_number)] | None = Field(
        default=None, description="POLLs per peer in each sweep"
    )
    continuous: bool = Field(default=False, description="repeat rounds until stopped")
    give_up: Annotated[int, Field(ge=0, le=255), BeforeValidator(whole_number)] | None = Field(
        default=None, description="skip a peer after this many misses"
    )
    channels: (
        Annotated[
            list[Annotated[int, Field(ge=1, le=255), BeforeValidator(whole_number)]],
            Field(min_length=1, max_length=64),
        ]
        | None
    ) = Field(
        default=None,
        description="radio channels to measure on, in turn (labels 1..255; docs/protocol.md section 10)",
    )

    @field_validator("channels")
    @classmethod
    def _distinct(cls, value: list[int] | None) -> list[int] | None:
        if value is not None and len(set(value)) != len(value):
            raise ValueError("a channel appears twice")
        return value


class SilentOut(OutModel):
    channel: int
    nodes: list[int] = Field(description="sensors that did not answer on this channel")


class ProgressOut(OutModel):
    nodes_total: int = Field(description="sensor turns in this round (one per sensor and channel)")
    nodes_done: int
    active: int | None
    samples: int
    reports_lost: int
    failed_nodes: list[int] = Field(description="sensors that answered on no channel")
    channel: int | None = Field(
        default=None, description="the channel of the pass under way (null: not known)"
    )
    silent: list[SilentOut] = Field(default_factory=list, description="per channel, the sensors silent on it")

    @classmethod
    def from_domain(cls, p: RoundProgress) -> ProgressOut:
        return cls(
            nodes_total=p.nodes_total,
            nodes_done=p.nodes_done,
            active=p.active,
            samples=p.samples,
            reports_lost=p.reports_lost,
            failed_nodes=list(p.failed_nodes),
            channel=p.channel,
            silent=[SilentOut(channel=c, nodes=list(nodes)) for c, nodes in p.silent],
        )


class RoundOut(OutModel):
    id: int
    state: RoundState
    wire_id: int
    reason: str | None
    progress: ProgressOut
    polls: int
    give_up: int
    tx_power: int | None
    continuous: bool
    started_at: datetime | None
    ended_at: datetime | None
    channels: list[int] = Field(default_factory=list, description="its channels, in order (empty: one)")

    @classmethod
    def from_domain(cls, r: Round) -> RoundOut:
        return cls(
            id=r.id,
            state=r.state.value,
            wire_id=r.wire_id,
            reason=r.reason,
            progress=ProgressOut.from_domain(r.progress),
            polls=r.polls,
            give_up=r.give_up,
            tx_power=r.tx_power,
            continuous=r.continuous,
            started_at=r.started_at,
            ended_at=r.ended_at,
            channels=list(r.channels),
        )


class RoundsOut(OutModel):
    """One page of the stored rounds, newest first."""

    rounds: list[RoundOut]
    total: int = Field(description="rounds stored")
    next: str | None = Field(description="pass as `after` for the next (older) page; null at the end")

    @classmethod
    def from_domain(cls, page: RoundsPage) -> RoundsOut:
        return cls(rounds=[RoundOut.from_domain(r) for r in page.rounds], total=page.total, next=page.next)


class RoundsQuery(QueryModel):
    after: Annotated[str, Field(pattern=r"^[0-9]{1,12}$")] | None = Field(
        default=None, description="the `next` of the previous page (a round id: older rounds follow)"
    )
    limit: int = Field(default=ROUNDS_PAGE_DEFAULT, ge=1, le=ROUNDS_PAGE_MAX, description="rounds per page")


class SampleOut(OutModel):
    tx: int
    rx: int
    rssi: float
    kind: str
    seq: int | None
    t: float | None = Field(description="seconds since the epoch")
    battery_mv: int | None
    tx_power: int | None
    channel: int | None = Field(
        default=None, description="the radio channel it was measured on (a label from 1); null: not recorded"
    )


class MeasurementsOut(OutModel):
    round: int
    total: int
    samples: list[SampleOut]
    next: str | None = Field(description="pass as `after` for the next page; null at the end")

    @classmethod
    def from_domain(cls, page: MeasurementsPage) -> MeasurementsOut:
        return cls(
            round=page.round,
            total=page.total,
            samples=[SampleOut.from_domain(s) for s in page.samples],
            next=page.next,
        )


class MeasurementsQuery(QueryModel):
    round: int = Field(ge=1, le=ROUND_ID_MAX)
    after: Annotated[str, Field(pattern=r"^[0-9]{1,19}$")] | None = Field(
        default=None, description="the `next` of the previous page (a decimal number)"
    )
    limit: int = Field(default=1000, ge=1, le=10000)
