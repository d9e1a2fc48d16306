"""The positions CSV: a sensor's id, x and y in metres, and optionally the time."""

from __future__ import annotations

import csv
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
