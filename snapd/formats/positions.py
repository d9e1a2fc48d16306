"""The positions CSV (a sensor's id, x and y in metres, and optionally the time) and the positions
JSON (one writer for ``snapd locate``, the API and the store)."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, Any, Literal

from snapd.domain import (
    CalibrationOrigin,
    CalibrationSource,
    Ellipse,
    MirrorPlace,
    NodeOffsets,
    NodePosition,
    Positions,
)
from snapd.errors import InputFileError
from snapd.formats.cells import dict_rows, float_cell, format_cell, int_cell, write_to


@dataclass(frozen=True, slots=True)
class PositionRow:
    id: int
    x: float
    y: float
    t: float | None = None


def read_positions_rows(path: str | Path) -> list[PositionRow]:
    """Every row of a positions CSV (``id,x,y`` and optionally ``t``)."""
    rows, _ = dict_rows(path, ("id", "x", "y"))
    out: list[PositionRow] = []
    for line, row in rows:
        t_text = row.get("t", "")
        out.append(
            PositionRow(
                id=int_cell(path, line, "id", row["id"], minimum=1),
                x=float_cell(path, line, "x", row["x"]),
                y=float_cell(path, line, "y", row["y"]),
                t=float_cell(path, line, "t", t_text) if t_text else None,
            )
        )
    if not out:
        raise InputFileError(str(path), "no positions after the header")
    return out


def read_positions_csv(path: str | Path) -> dict[int, tuple[float, float]]:
    """Static positions by sensor id; a sensor listed twice (without ``t``) is an error."""
    positions: dict[int, tuple[float, float]] = {}
    for k, row in enumerate(read_positions_rows(path)):
        if row.t is not None:
            # A track: keep each sensor's latest position.
            positions[row.id] = (row.x, row.y)
            continue
        if row.id in positions:
            raise InputFileError(str(path), f"sensor {row.id} is listed twice", line=k + 2, field="id")
        positions[row.id] = (row.x, row.y)
    return positions


def write_positions_csv(out: str | Path | IO[str], rows: Iterable[PositionRow]) -> None:
    rows = list(rows)
    with_t = any(r.t is not None for r in rows)

    def write(stream: IO[str]) -> None:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(("id", "x", "y", "t") if with_t else ("id", "x", "y"))
        for r in rows:
            cells = [str(r.id), format_cell(r.x), format_cell(r.y)]
            if with_t:
                cells.append(format_cell(r.t))
            writer.writerow(cells)

    write_to(out, write)


def positions_rows(positions: Mapping[int, tuple[float, float]], t: float | None = None) -> list[PositionRow]:
    return [PositionRow(id=i, x=x, y=y, t=t) for i, (x, y) in sorted(positions.items())]


ANCHOR_SPOT_M = 1e-6
"""Two anchors closer than this are at the same position."""
ANCHOR_LINE = 1e-6
"""Anchors whose spread across their best line is below this fraction of the spread along it lie
on one line."""


def anchor_problem(anchors: Mapping[int, tuple[float, float]]) -> str | None:
    """Why these anchors cannot fix the absolute frame, or None when they can (or when there are
    none: the relative frame). The one check of anchors: ``--anchors``, ``[estimator] anchors``
    and ``PUT /api/v1/anchors``. Anchors need finite, distinct positions, three or more of them,
    not all on one line (with fewer, or on a line, the frame's rotation or reflection is open)."""
    if not anchors:
        return None
    for node_id, (x, y) in anchors.items():
        if not (math.isfinite(x) and math.isfinite(y)):
            return f"sensor {node_id}: coordinates must be finite numbers, not ({x!r}, {y!r})"
    ids = sorted(anchors)
    for k, first in enumerate(ids):
        for second in ids[k + 1 :]:
            (x1, y1), (x2, y2) = anchors[first], anchors[second]
            if math.hypot(x1 - x2, y1 - y2) < ANCHOR_SPOT_M:
                return f"sensors {first} and {second} are both at ({x1:g}, {y1:g}): anchors need distinct positions"
    if len(anchors) < 3:
        return (
            f"too few anchors: {len(anchors)} given; the absolute frame needs 3 or more, not all on one"
            " line (give none for the relative frame)"
        )
    # The spread of the positions along and across their best line: the 2x2 scatter's eigenvalues.
    n = len(anchors)
    mx = sum(x for x, _ in anchors.values()) / n
    my = sum(y for _, y in anchors.values()) / n
    sxx = sum((x - mx) ** 2 for x, _ in anchors.values())
    syy = sum((y - my) ** 2 for _, y in anchors.values())
    sxy = sum((x - mx) * (y - my) for x, y in anchors.values())
    half_trace, root = (sxx + syy) / 2.0, math.hypot((sxx - syy) / 2.0, sxy)
    along, across = half_trace + root, max(half_trace - root, 0.0)
    if math.sqrt(across) <= ANCHOR_LINE * math.sqrt(along):
        return (
            f"the {n} anchors lie on one line: the absolute frame needs 3 or more not all on one line"
            " (give none for the relative frame)"
        )
    return None


def read_anchors_csv(path: str | Path) -> dict[int, tuple[float, float]]:
    """Anchors from a positions CSV, checked (``anchor_problem``): InputFileError naming the file."""
    anchors = read_positions_csv(path)
    problem = anchor_problem(anchors)
    if problem is not None:
        raise InputFileError(str(path), problem)
    return anchors


# -- the positions JSON -----------------------------------------------------------------------
# One writer for every positions JSON snapd produces: `snapd locate`'s file, the API's answers and
# events, and the store's copy. Optional keys appear only when their value is known.


def positions_to_dict(positions: Positions) -> dict[str, Any]:
    """The positions JSON (docs/formats.md) as a dict ready for ``json.dumps``.

    Raises ValueError for a sensor without finite coordinates (every sensor listed has them)."""
    out: dict[str, Any] = {
        "frame": positions.frame,
        "stage": positions.stage,
        "round": positions.round,
        "updated_at": _iso(positions.updated_at),
        "scale_known": positions.scale_known,
    }
    if positions.reflection_p is not None:
        out["reflection_p"] = positions.reflection_p
    if positions.calibration is not None:
        origin = positions.calibration_origin or CalibrationOrigin()
        out["calibration"] = {**positions.calibration, "source": origin.source.value, "name": origin.name}
    out["nodes"] = [_node_to_dict(n) for n in positions.nodes]
    out["info"] = _finite(dict(positions.info))
    return out


def positions_to_json(positions: Positions) -> str:
    """The positions JSON as compact text (no NaN or infinity: those are null or refused)."""
    return json.dumps(positions_to_dict(positions), separators=(",", ":"), allow_nan=False)


def _node_to_dict(n: NodePosition) -> dict[str, Any]:
    if not (math.isfinite(n.x) and math.isfinite(n.y)):
        raise ValueError(f"sensor {n.id}: positions must be finite")
    out: dict[str, Any] = {
        "id": n.id,
        "x": n.x,
        "y": n.y,
        "cov": [list(n.cov[0]), list(n.cov[1])],
        "localizable": n.localizable,
        "flags": list(n.flags),
        "flag_reasons": dict(n.reasons),
    }
    if n.links is not None:
        out["links"] = n.links
    if n.ellipse is not None:
        out["ellipse"] = _ellipse_to_dict(n.ellipse)
    if n.crb_m is not None:
        out["crb_m"] = n.crb_m
    if n.offsets is not None:
        o = n.offsets
        out["offset_db"] = o.total_db
        if o.tx_db is not None and o.rx_db is not None:
            out["tx_offset_db"] = o.tx_db
            out["rx_offset_db"] = o.rx_db
        out["offsets"] = {
            "total_db": o.total_db,
            "total_std_db": o.total_std_db,
            "tx_db": o.tx_db,
            "rx_db": o.rx_db,
            "tx_std_db": o.tx_std_db,
            "rx_std_db": o.rx_std_db,
        }
    if n.residual_rms is not None:
        out["residual_rms"] = n.residual_rms
    if n.mirror is not None:
        m = n.mirror
        if not (math.isfinite(m.x) and math.isfinite(m.y)):
            raise ValueError(f"sensor {n.id}: its mirror place must be finite")
        mirror: dict[str, Any] = {"x": m.x, "y": m.y, "cov": [list(m.cov[0]), list(m.cov[1])], "p": m.p}
        if m.ellipse is not None:
            mirror["ellipse"] = _ellipse_to_dict(m.ellipse)
        out["mirror"] = mirror
    return out


def _ellipse_to_dict(e: Ellipse) -> dict[str, float]:
    return {"major_m": e.major_m, "minor_m": e.minor_m, "angle_deg": e.angle_deg}


def _ellipse_from_dict(e: Mapping[str, Any] | None) -> Ellipse | None:
    if e is None:
        return None
    return Ellipse(float(e["major_m"]), float(e["minor_m"]), float(e["angle_deg"]))


def _cov_from(value: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    (xx, xy), (yx, yy) = value
    return ((float(xx), float(xy)), (float(yx), float(yy)))


def _mirror_from_dict(m: Mapping[str, Any] | None) -> MirrorPlace | None:
    if m is None:
        return None
    return MirrorPlace(
        x=float(m["x"]),
        y=float(m["y"]),
        cov=_cov_from(m.get("cov", ((0.0, 0.0), (0.0, 0.0)))),
        p=float(m["p"]),
        ellipse=_ellipse_from_dict(m.get("ellipse")),
    )


def positions_from_dict(data: Mapping[str, Any]) -> Positions:
    """A positions JSON read back (the store's copy; keys it lacks take their defaults)."""
    updated = data.get("updated_at")
    reflection = data.get("reflection_p")
    calibration = data.get("calibration")
    return Positions(
        nodes=tuple(_node_from_dict(n) for n in data.get("nodes", ())),
        frame="absolute" if data.get("frame") == "absolute" else "relative",
        stage=_stage(data.get("stage", "final")),
        round=None if data.get("round") is None else int(data["round"]),
        updated_at=None if updated is None else datetime.fromisoformat(str(updated)).astimezone(UTC),
        reflection_p=None if reflection is None else float(reflection),
        scale_known=bool(data.get("scale_known", True)),
        calibration=None
        if calibration is None
        else {k: v for k, v in calibration.items() if k not in ("source", "name")},
        calibration_origin=None if calibration is None else _origin(calibration),
        info=dict(data.get("info") or {}),
    )


def _origin(calibration: Mapping[str, Any]) -> CalibrationOrigin:
    try:
        source = CalibrationSource(calibration.get("source", "default"))
    except ValueError:
        source = CalibrationSource.DEFAULT
    name = calibration.get("name")
    return CalibrationOrigin(source, None if name is None else str(name))


def positions_from_json(text: str) -> Positions:
    return positions_from_dict(json.loads(text))


def _stage(value: object) -> Literal["none", "streaming", "final"]:
    if value == "none":
        return "none"
    return "streaming" if value == "streaming" else "final"


def _node_from_dict(n: Mapping[str, Any]) -> NodePosition:
    offsets = n.get("offsets")
    if offsets is None and n.get("offset_db") is not None:  # written before "offsets" existed
        offsets = {"total_db": n["offset_db"], "tx_db": n.get("tx_offset_db"), "rx_db": n.get("rx_offset_db")}
    return NodePosition(
        id=int(n["id"]),
        x=float(n["x"]),
        y=float(n["y"]),
        cov=_cov_from(n.get("cov", ((0.0, 0.0), (0.0, 0.0)))),
        localizable=bool(n.get("localizable", True)),
        flags=tuple(str(f) for f in n.get("flags", ())),
        reasons=tuple((str(k), str(v)) for k, v in (n.get("flag_reasons") or {}).items()),
        links=None if n.get("links") is None else int(n["links"]),
        ellipse=_ellipse_from_dict(n.get("ellipse")),
        crb_m=_opt_float(n.get("crb_m")),
        offsets=None
        if offsets is None
        else NodeOffsets(
            total_db=float(offsets["total_db"]),
            total_std_db=_opt_float(offsets.get("total_std_db")),
            tx_db=_opt_float(offsets.get("tx_db")),
            rx_db=_opt_float(offsets.get("rx_db")),
            tx_std_db=_opt_float(offsets.get("tx_std_db")),
            rx_std_db=_opt_float(offsets.get("rx_std_db")),
        ),
        residual_rms=_opt_float(n.get("residual_rms")),
        mirror=_mirror_from_dict(n.get("mirror")),
    )


def _opt_float(value: object) -> float | None:
    return None if value is None else float(value)  # type: ignore[arg-type]


def _iso(when: datetime | None) -> str | None:
    """ISO 8601 in UTC with a ``Z`` (timestamps in JSON)."""
    return None if when is None else when.astimezone(UTC).isoformat().replace("+00:00", "Z")


def _finite(value: Any) -> Any:
    """``value`` with every non-finite float made None (JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def finite_or_none(value: float | None) -> float | None:
    return value if value is not None and math.isfinite(value) else None
