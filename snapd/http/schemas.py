"""The HTTP API's pydantic models: what every request carries and every answer holds.

The OpenAPI document is generated from these (``snapd.http.openapi``). Requests forbid unknown
keys; answers are built from the domain dataclasses of ``snapd.service`` by ``from_domain``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, RootModel, field_validator

from snapd import query
from snapd.estimator.calibration import Calibration
from snapd.files import Sample
from snapd.service import (
    Anchor,
    Health,
    LinkStatus,
    MeasurementsPage,
    NodeInfo,
    NodePosition,
    Positions,
    Round,
    RoundProgress,
)


def _whole_number(value: object) -> object:
    """JSON Schema's "integer" includes 5.0: accept a float with no fraction as that int.

    In ``Annotated`` it goes after the ``Field`` bounds: before them, pydantic cannot map the
    bounds to JSON Schema (it writes raw ``ge``/``le`` instead of ``minimum``/``maximum``)."""
    if isinstance(value, float) and value.is_integer():
        return int(value)
    return value


Finite = Annotated[float, Field(allow_inf_nan=False)]
# A query point or bound, metres: a sensor network spans metres to kilometres; beyond 1000 km
# a number is a typo (and squares of it would overflow).
Coordinate = Annotated[float, Field(ge=-1e6, le=1e6, allow_inf_nan=False)]
SensorId = Annotated[int, Field(ge=1, le=65534), BeforeValidator(_whole_number)]


class _Out(BaseModel):
    model_config = ConfigDict(frozen=True)


class _In(BaseModel):
    """A JSON body: strict types (``false`` is not the number 0, ``"5"`` is not 5)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class _Query(BaseModel):
    """Query parameters: unknown ones are ignored (cache busters, tracking tags)."""

    model_config = ConfigDict(extra="ignore", frozen=True)


class ErrorOut(_Out):
    """Every 4xx (and the rare 5xx) answer."""

    error: str = Field(description="a short machine-readable code, e.g. not_found, invalid_request")
    detail: Any = Field(default=None, description="what exactly is wrong (text or a list of problems)")


class EmptyIn(_In):
    """No values (a body is optional)."""


class LinkOut(_Out):
    """The ``link`` event: the serial link went up or down."""

    state: Literal["up", "down"]
    reason: str

    @classmethod
    def from_domain(cls, link: LinkStatus) -> LinkOut:
        return cls(state=link.state, reason=link.reason)


class HealthOut(_Out):
    status: Literal["ok"]
    link: Literal["up", "down"]
    serial: str
    round: int | None
    nodes: int
    uptime_s: float
    version: str

    @classmethod
    def from_domain(cls, h: Health) -> HealthOut:
        return cls(
            status=h.status,
            link=h.link,
            serial=h.serial,
            round=h.round,
            nodes=h.nodes,
            uptime_s=h.uptime_s,
            version=h.version,
        )


class NodeOut(_Out):
    id: int
    last_seen: datetime | None
    battery_mv: int | None
    rssi_kind: Literal["dbm", "adc"]
    tx_power: int | None
    state: str
    fw_version: int | None
    relay: bool
    warning: str | None

    @classmethod
    def from_domain(cls, n: NodeInfo) -> NodeOut:
        return cls(
            id=n.id,
            last_seen=n.last_seen,
            battery_mv=n.battery_mv,
            rssi_kind=n.rssi_kind,
            tx_power=n.tx_power,
            state=n.state,
            fw_version=n.fw_version,
            relay=n.relay,
            warning=n.warning,
        )


class NodesOut(_Out):
    nodes: list[NodeOut]


class NodePositionOut(_Out):
    id: int
    x: float
    y: float
    cov: list[list[float]] = Field(description="2x2 covariance in m^2, in the frame of the positions")
    localizable: bool
    flags: list[str]

    @classmethod
    def from_domain(cls, n: NodePosition) -> NodePositionOut:
        return cls(
            id=n.id,
            x=n.x,
            y=n.y,
            cov=[list(n.cov[0]), list(n.cov[1])],
            localizable=n.localizable,
            flags=list(n.flags),
        )


class PositionsOut(_Out):
    """The positions JSON of INTERFACE.md."""

    frame: Literal["relative", "absolute"]
    stage: Literal["none", "streaming", "final"]
    round: int | None
    updated_at: datetime | None
    nodes: list[NodePositionOut]

    @classmethod
    def from_domain(cls, p: Positions) -> PositionsOut:
        return cls(
            frame=p.frame,
            stage=p.stage,
            round=p.round,
            updated_at=p.updated_at,
            nodes=[NodePositionOut.from_domain(n) for n in p.nodes],
        )


class RoundIn(_In):
    """The body of POST /api/v1/rounds; omitted values take the configured defaults."""

    polls: Annotated[int, Field(ge=1, le=65535), BeforeValidator(_whole_number)] | None = Field(
        default=None, description="POLLs per peer in each sweep"
    )
    continuous: bool = Field(default=False, description="repeat rounds until stopped")
    give_up: Annotated[int, Field(ge=0, le=255), BeforeValidator(_whole_number)] | None = Field(
        default=None, description="skip a peer after this many misses"
    )


class ProgressOut(_Out):
    nodes_total: int
    nodes_done: int
    active: int | None
    samples: int
    reports_lost: int
    failed_nodes: list[int]

    @classmethod
    def from_domain(cls, p: RoundProgress) -> ProgressOut:
        return cls(
            nodes_total=p.nodes_total,
            nodes_done=p.nodes_done,
            active=p.active,
            samples=p.samples,
            reports_lost=p.reports_lost,
            failed_nodes=list(p.failed_nodes),
        )


class RoundOut(_Out):
    id: int
    state: Literal["pending", "running", "complete", "stopped", "failed"]
    wire_id: int
    reason: str | None
    progress: ProgressOut
    polls: int
    give_up: int
    tx_power: int | None
    continuous: bool
    started_at: datetime | None
    ended_at: datetime | None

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
        )


class RoundsOut(_Out):
    rounds: list[RoundOut]


class SampleOut(_Out):
    tx: int
    rx: int
    rssi: float
    kind: str
    seq: int | None
    t: float | None = Field(description="seconds since the epoch")
    battery_mv: int | None
    tx_power: int | None

    @classmethod
    def from_domain(cls, s: Sample) -> SampleOut:
        return cls(
            tx=s.tx,
            rx=s.rx,
            rssi=s.rssi,
            kind=s.kind,
            seq=s.seq,
            t=s.t,
            battery_mv=s.battery_mv,
            tx_power=s.tx_power,
        )


class MeasurementsOut(_Out):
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


ROUND_ID_MAX = 999_999_999_999
"""The largest round id a request may name (12 digits, as in the path): the store's ids are
64-bit, and a larger number must be a 422, not an overflow in SQLite (a 500)."""


class MeasurementsQuery(_Query):
    round: int = Field(ge=1, le=ROUND_ID_MAX)
    after: Annotated[str, Field(pattern=r"^[0-9]{1,19}$")] | None = Field(
        default=None, description="the `next` of the previous page (a decimal number)"
    )
    limit: int = Field(default=1000, ge=1, le=10000)


class _OnPositions(_Query):
    round: int | None = Field(
        default=None,
        ge=1,
        le=ROUND_ID_MAX,
        description="query that round's final positions instead of the latest ones",
    )


class NearestQuery(_OnPositions):
    x: Coordinate
    y: Coordinate


class WithinQuery(_OnPositions):
    x: Coordinate
    y: Coordinate
    r: Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)]


class RegionQuery(_OnPositions):
    """Any two opposite corners: the bounds are sorted, so xmax below xmin is the same box."""

    xmin: Coordinate
    ymin: Coordinate
    xmax: Coordinate
    ymax: Coordinate


class DistanceQuery(_OnPositions):
    a: SensorId
    b: SensorId


class HitOut(_Out):
    id: int
    x: float
    y: float
    distance: float = Field(description="metres from the query point (a region: from its centre)")
    distance_sd: float = Field(description="first-order standard deviation of the distance, metres")
    p_inside: float | None = Field(description="probability that the sensor is inside (within, region)")

    @classmethod
    def from_domain(cls, h: query.Hit) -> HitOut:
        return cls(id=h.id, x=h.x, y=h.y, distance=h.distance, distance_sd=h.distance_sd, p_inside=h.p_inside)


class QueryOut(_Out):
    """A query's answer in the frame of the positions it was computed on."""

    frame: Literal["relative", "absolute"]
    stage: Literal["none", "streaming", "final"]
    round: int | None
    nodes: list[HitOut]
    excluded: list[int] = Field(description="sensors left out because they are not localizable")


class NearestOut(QueryOut):
    nearest: HitOut | None = Field(description="the nearest sensor, or null when none is localized")


class DistanceOut(_Out):
    frame: Literal["relative", "absolute"]
    stage: Literal["none", "streaming", "final"]
    round: int | None
    a: int
    b: int
    distance: float
    distance_sd: float


# Bounds far beyond any radio (a = -10 n_p, c = RSSI at 1 m in dBm or ADC counts): they only stop
# numbers that would make the estimator overflow.
def _nonzero(value: float) -> float:
    if value == 0.0:
        raise ValueError("a = 0 means RSSI does not depend on distance")
    return value


# a = 0 is no model at all; the schema says so too ("not": {"const": 0}).
Slope = Annotated[
    float,
    Field(ge=-1000, le=1000, allow_inf_nan=False, json_schema_extra={"not": {"const": 0}}),
    AfterValidator(_nonzero),
]
Level = Annotated[float, Field(ge=-1e5, le=1e5, allow_inf_nan=False)]
Scale = Annotated[float, Field(gt=0, le=1e6, allow_inf_nan=False)]
Spread = Annotated[float, Field(gt=0, le=1000, allow_inf_nan=False)]
Offset = Annotated[float, Field(ge=-1000, le=1000, allow_inf_nan=False)]


NodeKey = Annotated[str, Field(pattern=r"^[1-9][0-9]{0,4}$")]


class NodeCalibrationIn(_In):
    a: Slope | None = None
    b: Scale | None = None
    c: Level | None = None
    tx_offset_db: Offset = 0.0


class CalibrationIn(_In):
    """The body of PUT /api/v1/calibration: the calibration TOML's ``[calibration]`` table as JSON."""

    unit: Literal["dbm", "adc"] = "dbm"
    a: Slope = -23.0
    b: Scale = 1.0
    c: Level = -37.7
    sigma_db: Spread = 3.9
    nodes: dict[NodeKey, NodeCalibrationIn] = Field(
        default_factory=dict,
        description="per-sensor entries by id",
        json_schema_extra={"additionalProperties": False},
    )


class NodeCalibrationOut(_Out):
    a: float | None = None
    b: float | None = None
    c: float | None = None
    tx_offset_db: float = 0.0


class CalibrationOut(_Out):
    """The calibration in use (INTERFACE.md: the TOML's content as JSON)."""

    unit: Literal["dbm", "adc"]
    a: float
    b: float
    c: float
    sigma_db: float
    nodes: dict[str, NodeCalibrationOut]

    @classmethod
    def from_domain(cls, cal: Calibration) -> CalibrationOut:
        return cls(
            unit=cal.unit,
            a=cal.a,
            b=cal.b,
            c=cal.c,
            sigma_db=cal.sigma_db,
            nodes={
                str(node_id): NodeCalibrationOut(a=n.a, b=n.b, c=n.c, tx_offset_db=n.tx_offset_db)
                for node_id, n in sorted(cal.nodes.items())
            },
        )


class AnchorIn(_In):
    id: SensorId
    x: Coordinate
    y: Coordinate


class AnchorsIn(RootModel[list[AnchorIn]]):
    """The body of PUT /api/v1/anchors: ``[{"id", "x", "y"}]`` (an empty list: none); each id at
    most once (JSON Schema cannot say "unique by id": a repeated id is a 422)."""

    @field_validator("root")
    @classmethod
    def _unique(cls, anchors: list[AnchorIn]) -> list[AnchorIn]:
        seen: set[int] = set()
        for anchor in anchors:
            if anchor.id in seen:
                raise ValueError(f"sensor {anchor.id} is listed twice")
            seen.add(anchor.id)
        return anchors


class AnchorOut(_Out):
    id: int
    x: float
    y: float

    @classmethod
    def from_domain(cls, a: Anchor) -> AnchorOut:
        return cls(id=a.id, x=a.x, y=a.y)


class AnchorsOut(RootModel[list[AnchorOut]]):
    """Anchors (or the simulator's true positions): ``[{"id", "x", "y"}]``, metres."""
