"""The positions CSV: a sensor's id, x and y in metres, and optionally the time."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from snapd.errors import InputFileError
from snapd.formats.cells import dict_rows, float_cell, format_cell, int_cell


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

    if isinstance(out, str | Path):
        with open(out, "w", encoding="utf-8", newline="") as stream:
            write(stream)
    else:
        write(out)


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
