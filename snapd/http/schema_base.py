"""What the HTTP models share: number types with their bounds, and the three model bases
(answers, strict JSON bodies, lax query strings)."""

from __future__ import annotations

from typing import Annotated, Any, Self

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field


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
