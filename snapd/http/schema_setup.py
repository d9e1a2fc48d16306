"""The models of the calibration and anchors (``/api/v1/calibration``, ``/api/v1/anchors``):
bounded on the way in, as they are on the way out (what a file allowed is shown, never refused)."""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, Field, RootModel, field_validator

from snapd.estimator import Calibration
from snapd.formats import LEVEL_MAX, OFFSET_MAX, SCALE_MAX, SLOPE_MAX, SPREAD_MAX, calibration_to_dict
from snapd.http.schema_base import BodyModel, Coordinate, OutModel, RssiUnit, SensorId


def _nonzero(value: float) -> float:
    if value == 0.0:
        raise ValueError("a = 0 means RSSI does not depend on distance")
    return value


# a = 0 is no model at all; the schema says so too ("not": {"const": 0}).
# The bounds of formats.calibration_problems (the one check, which also wants a's sign to match
# the unit: that needs the unit, so it is not in the schema).
Slope = Annotated[
    float,
    Field(ge=-SLOPE_MAX, le=SLOPE_MAX, allow_inf_nan=False, json_schema_extra={"not": {"const": 0}}),
    AfterValidator(_nonzero),
]
Level = Annotated[float, Field(ge=-LEVEL_MAX, le=LEVEL_MAX, allow_inf_nan=False)]
Scale = Annotated[float, Field(gt=0, le=SCALE_MAX, allow_inf_nan=False)]
Spread = Annotated[float, Field(gt=0, le=SPREAD_MAX, allow_inf_nan=False)]
Offset = Annotated[float, Field(ge=-OFFSET_MAX, le=OFFSET_MAX, allow_inf_nan=False)]


NodeKey = Annotated[str, Field(pattern=r"^[1-9][0-9]{0,4}$")]
ChannelKey = Annotated[str, Field(pattern=r"^[1-9][0-9]{0,9}$")]


class NodeCalibrationIn(BodyModel):
    a: Slope | None = None
    b: Scale | None = None
    c: Level | None = None
    tx_offset_db: Offset = 0.0


class ChannelCalibrationIn(BodyModel):
    c: Level


class CalibrationIn(BodyModel):
    """The body of PUT /api/v1/calibration: the calibration TOML's ``[calibration]`` table as JSON."""

    unit: RssiUnit = "dbm"
    a: Slope = -23.0
    b: Scale = 1.0
    c: Level = -37.7
    sigma_db: Spread = 3.9
    nodes: dict[NodeKey, NodeCalibrationIn] = Field(
        default_factory=dict,
        description="per-sensor entries by id",
        json_schema_extra={"additionalProperties": False},
    )
    channels: dict[ChannelKey, ChannelCalibrationIn] = Field(
        default_factory=dict,
        description="per-channel intercepts by channel label (docs/estimation.md, 'Channels')",
        json_schema_extra={"additionalProperties": False},
    )


class NodeCalibrationOut(OutModel):
    a: float | None = None
    b: float | None = None
    c: float | None = None
    tx_offset_db: float = 0.0


class ChannelCalibrationOut(OutModel):
    c: float


class CalibrationOut(OutModel):
    """The calibration in use (the calibration TOML's content as JSON: docs/formats.md)."""

    unit: RssiUnit
    a: float
    b: float
    c: float
    sigma_db: float
    nodes: dict[str, NodeCalibrationOut] = Field(default_factory=dict)
    channels: dict[str, ChannelCalibrationOut] = Field(default_factory=dict)

    @classmethod
    def from_domain(cls, cal: Calibration) -> CalibrationOut:
        # The TOML's [calibration] table as plain values: one writer for the file and the JSON.
        return cls.model_validate(calibration_to_dict(cal))


class AnchorIn(BodyModel):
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


class AnchorOut(OutModel):
    id: int
    x: float
    y: float


class AnchorsOut(RootModel[list[AnchorOut]]):
    """Anchors (or the simulator's true positions): ``[{"id", "x", "y"}]``, metres."""
