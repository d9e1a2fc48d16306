"""Output of the client commands: aligned tables for a person, JSON for a program."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from datetime import UTC, datetime
from typing import Any, TextIO

NUMERIC = frozenset("0123456789.-+e")


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """Columns padded to their widest cell; numbers right-aligned, text left-aligned."""
    cells = [[cell_text(c) for c in row] for row in rows]
    widths = [len(h) for h in headers]
    for row in cells:
        for i, text in enumerate(row):
            widths[i] = max(widths[i], len(text))
    right = [
        any(row[i] != "-" for row in cells) and all(_is_number(row[i]) for row in cells)
        for i in range(len(headers))
    ]

    def line(values: Sequence[str]) -> str:
        parts = [v.rjust(w) if r else v.ljust(w) for v, w, r in zip(values, widths, right, strict=True)]
        return "  ".join(parts).rstrip()

    return "\n".join([line(list(headers)), *(line(row) for row in cells)]) + "\n"


def _is_number(text: str) -> bool:
    return text == "-" or (bool(text) and set(text) <= NUMERIC)


def cell_text(value: object) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return "-" if not math.isfinite(value) else f"{value:.2f}"
    return str(value)


def when(iso: str | None) -> str:
    """An API time (ISO 8601, UTC) as ``YYYY-MM-DD HH:MM:SS UTC``; ``-`` for none."""
    if not iso:
        return "-"
    try:
        moment = datetime.fromisoformat(iso.replace("Z", "+00:00"))
    except ValueError:
        return iso
    if moment.tzinfo is not None:
        moment = moment.astimezone(UTC)
    return moment.strftime("%Y-%m-%d %H:%M:%S UTC")


def duration(seconds: float) -> str:
    """``3 h 02 min``, ``4 min 07 s``, ``12 s``."""
    s = int(seconds)
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


def print_json(value: Any, stream: TextIO | None = None) -> None:
    out = stream or sys.stdout
    out.write(json.dumps(value, indent=2) + "\n")


def pairs(rows: Sequence[tuple[str, object]]) -> str:
    """``key  value`` lines, the keys padded to the widest."""
    width = max(len(k) for k, _ in rows)
    return "".join(f"{k.ljust(width)}  {cell_text(v)}\n" for k, v in rows)
