"""Domain values <-> the JSON and column values stored in SQLite (no SQL here)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from datetime import UTC, datetime
from typing import cast, get_args

from snapd.domain import Anchor, NodeState, RoundProgress
from snapd.estimator import Calibration
from snapd.formats import calibration_from_dict, calibration_to_dict


def to_epoch(when: datetime | None) -> float | None:
    return None if when is None else when.timestamp()


def from_epoch(seconds: float | None) -> datetime | None:
    return None if seconds is None else datetime.fromtimestamp(seconds, UTC)


def iso(when: datetime | None) -> str | None:
    """ISO 8601 in UTC with a ``Z`` (as every time in JSON: docs/formats.md)."""
    return None if when is None else when.astimezone(UTC).isoformat().replace("+00:00", "Z")


def node_state(text: str) -> NodeState:
    """A stored sensor state; one this version does not know (``unknown`` from an older
    database) reads as ``idle``, which it is until a round runs."""
    for state in get_args(NodeState):
        if text == state:
            return cast(NodeState, state)
    return "idle"


def progress_to_json(progress: RoundProgress) -> str:
    return json.dumps(asdict(progress), separators=(",", ":"))


def progress_from_json(text: str) -> RoundProgress:
    data = json.loads(text)
    known = {k: v for k, v in data.items() if k in RoundProgress.__dataclass_fields__}
    if "failed_nodes" in known:
        known["failed_nodes"] = tuple(known["failed_nodes"])
    if "silent" in known:
        known["silent"] = tuple((int(channel), tuple(nodes)) for channel, nodes in known["silent"])
    return RoundProgress(**known)


def calibration_to_json(calibration: Calibration) -> str:
    return json.dumps(calibration_to_dict(calibration), separators=(",", ":"))


def calibration_from_json(text: str, source: str) -> Calibration:
    return calibration_from_dict(json.loads(text), source)


def anchors_to_json(anchors: Sequence[Anchor]) -> str:
    return json.dumps([asdict(a) for a in anchors], separators=(",", ":"))


def anchors_from_json(text: str) -> list[Anchor]:
    return [Anchor(id=int(a["id"]), x=float(a["x"]), y=float(a["y"])) for a in json.loads(text)]
