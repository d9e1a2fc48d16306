"""The measurements CSV straight to columns (``SampleColumns``): the batch solve's reader.

``read_measurements_csv`` builds one ``Sample`` a row, each cell through its own check; at the
285,000 rows of a 10,000-sensor file that is a second. Here a plain file (no quote, no NUL, no lone
carriage return, every row exactly as wide as the header, no blank row) is split once and each
column converted by one call over all its cells. Any other file, and any cell that does not
convert or check out, goes to ``read_measurements_csv`` instead, which takes the file or refuses
it with its own words (file, line, field): both readers give the same samples
(tests/formats/test_measurement_columns.py)."""

from __future__ import annotations

import csv
import math
import operator
from collections.abc import Callable, Sequence
from itertools import repeat
from pathlib import Path
from typing import TypeVar

from snapd.domain import SampleColumns
from snapd.formats.cells import read_text
from snapd.formats.measurements import ACTIVE_COLUMN, CHANNEL_COLUMN, RSSI_KINDS, read_measurements_csv

T = TypeVar("T", int, float)
SPACES = " \t\v\f\x1c\x1d\x1e\x1f"  # what str.strip strips in ASCII text, but the line ends


class _NotPlain(Exception):
    """The file or a cell needs the row reader (its checks and its error messages)."""


def read_measurement_columns(path: str | Path) -> SampleColumns:
    """Every sample of a measurements CSV as columns; InputFileError as ``read_measurements_csv``."""
    try:
        return _plain_columns(read_text(path))
    except _NotPlain:
        return SampleColumns.from_samples(read_measurements_csv(path))


def _plain_columns(text: str) -> SampleColumns:
    if "\r" in text:
        text = text.replace("\r\n", "\n")  # what the csv module reads as one line end
        if "\r" in text:
            raise _NotPlain
    if '"' in text or "\0" in text:
        raise _NotPlain
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()
    if len(lines) < 2 or max(map(len, lines)) > csv.field_size_limit():
        raise _NotPlain
    header = [h.strip().lower() for h in lines[0].split(",")]
    width = len(header)
    body = lines[1:]
    if list(map(str.count, body, repeat(","))).count(width - 1) != len(body):
        raise _NotPlain  # a short, long or blank row
    column = {h: k for k, h in enumerate(header)}  # a repeated name: its last column, as the row reader
    if not all(name in column for name in ("tx", "rx", "rssi")):
        raise _NotPlain
    flat = ",".join(body).split(",")
    n = len(body)
    # Cells are stripped as the row reader strips them, unless the text has no space to strip.
    padded = not text.isascii() or any(c in text for c in SPACES)

    def cells(name: str) -> list[str] | None:
        k = column.get(name)
        if k is None:
            return None
        return list(map(str.strip, flat[k::width])) if padded else flat[k::width]

    tx = _whole(cells("tx"))
    rx = _whole(cells("rx"))
    if any(map(operator.eq, tx, rx)):
        raise _NotPlain
    rssi = _numbers(cells("rssi"), float)
    if not all(map(math.isfinite, rssi)):
        raise _NotPlain
    kind = _kinds(cells("kind"), n)
    t = _optional(cells("t"), float, n)
    if not all(math.isfinite(v) for v in t if v is not None):
        raise _NotPlain
    channel = _optional(cells(CHANNEL_COLUMN), int, n)
    active = _optional(cells(ACTIVE_COLUMN), int, n)
    if not all(c >= 1 for c in channel if c is not None) or not all(
        a is None or a in (a_tx, a_rx) for a, a_tx, a_rx in zip(active, tx, rx, strict=True)
    ):
        raise _NotPlain
    return SampleColumns(
        tx,
        rx,
        rssi,
        kind,
        _optional(cells("round"), int, n),
        _optional(cells("seq"), int, n),
        t,
        _optional(cells("battery_mv"), int, n),
        _optional(cells("tx_power"), int, n),
        channel,
        active,
    )


def _numbers(cells: Sequence[str] | None, convert: Callable[[str], T]) -> list[T]:
    if cells is None:
        raise _NotPlain
    try:
        return list(map(convert, cells))
    except ValueError:
        raise _NotPlain from None


def _whole(cells: Sequence[str] | None) -> list[int]:
    """Sensor ids: whole numbers of at least 1."""
    values = _numbers(cells, int)
    if min(values) < 1:
        raise _NotPlain
    return values


def _optional(cells: Sequence[str] | None, convert: Callable[[str], T], n: int) -> list[T | None]:
    """An optional column's values, None for an empty cell (or the whole column when absent)."""
    if cells is None or not any(cells):
        return [None] * n
    if all(cells):
        return _numbers(cells, convert)  # type: ignore[return-value]
    try:
        return [convert(c) if c else None for c in cells]
    except ValueError:
        raise _NotPlain from None


def _kinds(cells: Sequence[str] | None, n: int) -> list[str]:
    if cells is None:
        return ["dbm"] * n
    named = {c: (c or "dbm").lower() for c in set(cells)}
    if not all(k in RSSI_KINDS for k in named.values()):
        raise _NotPlain
    return list(map(named.__getitem__, cells))
