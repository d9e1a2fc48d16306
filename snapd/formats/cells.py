"""Text to typed cells for every file format: each error names the file, the line and the field."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO

from snapd.errors import InputFileError


def read_text(path: str | Path) -> str:
    if not str(path).strip():
        # Path("") is the current directory: "is a directory" would not say what went wrong.
        raise InputFileError("''", "an empty file name (a variable that was not set?)")
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(str(path), "no such file") from None
    except IsADirectoryError:
        raise InputFileError(str(path), "is a directory, not a file") from None
    except PermissionError:
        raise InputFileError(str(path), "permission denied") from None
    except UnicodeDecodeError as err:
        raise InputFileError(str(path), f"not UTF-8 text ({err.reason} at byte {err.start})") from None
    except OSError as err:
        raise InputFileError(str(path), err.strerror or str(err)) from None


def cell_rows(path: str | Path, required: Sequence[str]) -> tuple[list[tuple[int, list[str]]], list[str]]:
    """(line, cells padded to the header's width, not yet stripped) of every non-blank row, and
    the header."""
    text = read_text(path)
    if not text.strip():
        raise InputFileError(str(path), "the file is empty (a header row is needed)")
    reader = csv.reader(io.StringIO(text))
    try:
        header = [h.strip().lower() for h in next(reader)]
    except csv.Error as err:
        raise InputFileError(str(path), f"unreadable CSV: {err}", line=1) from None
    missing = [c for c in required if c not in header]
    if missing:
        raise InputFileError(str(path), f"missing column(s) {', '.join(missing)} in the header", line=1)
    width = len(header)
    rows: list[tuple[int, list[str]]] = []
    try:
        for row in reader:
            if not "".join(row).strip():  # no cells, or only blank ones
                continue
            if len(row) < width:
                row += [""] * (width - len(row))
            rows.append((reader.line_num, row))
    except csv.Error as err:
        raise InputFileError(str(path), f"unreadable CSV: {err}", line=reader.line_num) from None
    return rows, header


def dict_rows(
    path: str | Path, required: Sequence[str]
) -> tuple[list[tuple[int, dict[str, str]]], list[str]]:
    rows, header = cell_rows(path, required)
    return [(line, {h: cells[k].strip() for k, h in enumerate(header)}) for line, cells in rows], header


def int_cell(path: str | Path, line: int, name: str, text: str, *, minimum: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputFileError(str(path), f"{text!r} is not a whole number", line=line, field=name) from None
    if minimum is not None and value < minimum:
        raise InputFileError(str(path), f"{value} is below {minimum}", line=line, field=name)
    return value


def float_cell(path: str | Path, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputFileError(str(path), f"{text!r} is not a number", line=line, field=name) from None
    if not math.isfinite(value):
        raise InputFileError(str(path), f"{text!r} is not a finite number", line=line, field=name)
    return value


def whole_cell(path: str | Path, line: int, name: str, text: str) -> int:
    """A sensor id: a whole number of at least 1 (``_int``'s errors)."""
    try:
        value = int(text)
    except ValueError:
        return int_cell(path, line, name, text, minimum=1)
    return value if value >= 1 else int_cell(path, line, name, text, minimum=1)


def format_cell(value: float | int | str | None) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return (
            repr(value) if not value.is_integer() else str(int(value)) if abs(value) < 1e15 else repr(value)
        )
    return str(value)


def write_to(out: str | Path | IO[str], write: Callable[[IO[str]], None]) -> None:
    """Run ``write`` on ``out``: a path (created or replaced, UTF-8) or an open text stream."""
    if isinstance(out, str | Path):
        with open(out, "w", encoding="utf-8", newline="") as stream:
            write(stream)
    else:
        write(out)
