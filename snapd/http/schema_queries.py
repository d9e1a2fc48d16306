"""The models of the SNAP queries (``/api/v1/query/...``): parameters and answers."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, ValidationInfo, field_validator

from snapd.http.schema_base import Coordinate, Frame, OutModel, QueryModel, SensorId, Stage

ROUND_ID_MAX = 999_999_999_999
"""The largest round id a request may name (12 digits, as in the path): the store's ids are
64-bit, and a larger number must be a 422, not an overflow in SQLite (a 500)."""


class _OnPositions(QueryModel):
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
    """The rectangle xmin <= x <= xmax, ymin <= y <= ymax; a maximum below its minimum is a 422
    (a swapped pair is more likely a mistake than a box meant)."""

    xmin: Coordinate
    ymin: Coordinate
    xmax: Coordinate
    ymax: Coordinate

    @field_validator("xmax", "ymax")
    @classmethod
    def _not_below_the_minimum(cls, value: float, info: ValidationInfo) -> float:
        axis = info.field_name[0] if info.field_name else "x"
        low = info.data.get(f"{axis}min")
        if low is not None and value < low:
            raise ValueError(f"{axis}max ({value:g}) is below {axis}min ({low:g})")
        return value


class DistanceQuery(_OnPositions):
    a: SensorId
    b: SensorId


class HitOut(OutModel):
    id: int
    x: float
    y: float
    distance: float = Field(description="metres from the query point (a region: from its centre)")
    distance_sd: float = Field(description="first-order standard deviation of the distance, metres")
    p_inside: float | None = Field(description="probability that the sensor is inside (within, region)")


class QueryOut(OutModel):
    """A query's answer in the frame of the positions it was computed on."""

    frame: Frame
    stage: Stage
    round: int | None
    nodes: list[HitOut]
    excluded: list[int] = Field(description="sensors left out because they are not localizable")


class NearestOut(QueryOut):
    nearest: HitOut | None = Field(description="the nearest sensor, or null when none is localized")


class DistanceOut(OutModel):
    frame: Frame
    stage: Stage
    round: int | None
    a: int
    b: int
    distance: float
    distance_sd: float


# Bounds far beyond any radio (a = -10 n_p, c = RSSI at 1 m in dBm or ADC counts): they only stop
# numbers that would make the estimator overflow.
