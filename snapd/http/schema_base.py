"""What the HTTP models share: number types with their bounds, the enumerations, and the three
model bases (answers, strict JSON bodies, lax query strings).

Each enumeration is a named type (``TypeAliasType``), so that the OpenAPI document holds it once
under ``components/schemas`` and every field refers to it: a generated client gets one
``Frame`` type, not one copy per model that has a frame."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field
from typing_extensions import TypeAliasType

from snapd import domain


def whole_number(value: object) -> object:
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
SensorId = Annotated[int, Field(ge=1, le=65534), BeforeValidator(whole_number)]


Frame = TypeAliasType(
    "Frame",
    Annotated[
        Literal["relative", "absolute"],
        Field(
            description="relative: the sensors' geometry only (any rotation, reflection and shift of it"
            " fits the data); absolute: the anchors' frame, in metres"
        ),
    ],
)
Stage = TypeAliasType(
    "Stage",
    Annotated[
        Literal["none", "streaming", "final"],
        Field(
            description="none: nothing estimated yet; streaming: updated as a round's samples arrive;"
            " final: a round's closing batch solve"
        ),
    ],
)
RoundState = TypeAliasType(
    "RoundState",
    Annotated[
        Literal["pending", "running", "complete", "stopped", "failed"],
        Field(description="a round's lifecycle; complete, stopped and failed are final"),
    ],
)
NodeState = TypeAliasType(
    "NodeState",
    Annotated[
        domain.NodeState,
        Field(
            description="active: its turn in the running round; passive: in the running round, not its"
            " turn; failed: did not complete its turn (running or last round); idle: no round runs;"
            " unsupported: announces another protocol version, left out of rounds"
        ),
    ],
)
Flag = TypeAliasType(
    "Flag",
    Annotated[
        Literal[
            "no_links",
            "too_few_links",
            "disconnected",
            "not_rigid",
            "flip_ambiguous",
            "outlier",
            "biased",
            "moving",
        ],
        Field(
            description="how far to trust a position: no_links, too_few_links, disconnected, not_rigid"
            " and flip_ambiguous make it not localizable (flip_ambiguous with a mirror place: the"
            " frame's reflection is uncertain, it is at one of two places); outlier: its links"
            " disagree with the fit;"
            " biased: its RSSI is offset from the others'; moving: it moved during the round"
        ),
    ],
)
ResetReason = TypeAliasType(
    "ResetReason",
    Annotated[
        domain.ResetReason,
        Field(
            description="restarted: the id is another daemon process's; too_old: more events passed than"
            " the replay buffer keeps (http.sse_replay_events); unknown_id: not an id this daemon issued"
        ),
    ],
)
LinkState = TypeAliasType(
    "LinkState",
    Annotated[Literal["up", "down"], Field(description="the serial link to the relay mote")],
)
RssiUnit = TypeAliasType(
    "RssiUnit",
    Annotated[
        Literal["dbm", "adc"],
        Field(description="dbm: RSSI in dBm; adc: the CC1000's raw 10-bit ADC reading (higher is weaker)"),
    ],
)


class OutModel(BaseModel):
    """An answer: built from domain values by ``from_domain``, never from a request."""

    model_config = ConfigDict(frozen=True, from_attributes=True)

    @classmethod
    def from_domain(cls, value: Any) -> Self:
        """The answer read from the domain value's attributes of the same names (an answer whose
        fields are not plain copies overrides this)."""
        return cls.model_validate(value, from_attributes=True)


class BodyModel(BaseModel):
    """A JSON body: strict types (``false`` is not the number 0, ``"5"`` is not 5)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class QueryModel(BaseModel):
    """Query parameters: unknown ones are ignored (cache busters, tracking tags)."""

    model_config = ConfigDict(extra="ignore", frozen=True)
