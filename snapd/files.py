"""The file formats of INTERFACE.md: measurements CSV, positions CSV, calibration TOML.

Readers raise ``InputFileError`` naming the file, the line and the field; writers take plain
domain values. No numpy here: this is the edge where text becomes typed values.
"""

from __future__ import annotations

import csv
import gc
import io
import math
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from snapd.domain import Sample
from snapd.errors import InputFileError
from snapd.estimator.calibration import Calibration, NodeCalibration, Unit

RSSI_KINDS = ("dbm", "adc")
MEASUREMENT_COLUMNS = ("tx", "rx", "rssi", "round", "seq", "t", "kind", "battery_mv", "tx_power")


def _open_text(path: str | Path) -> str:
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


def _cell_rows(path: str | Path, required: Sequence[str]) -> tuple[list[tuple[int, list[str]]], list[str]]:
    """(line, cells padded to the header's width, not yet stripped) of every non-blank row, and
    the header."""
    text = _open_text(path)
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


def _rows(path: str | Path, required: Sequence[str]) -> tuple[list[tuple[int, dict[str, str]]], list[str]]:
    rows, header = _cell_rows(path, required)
    return [(line, {h: cells[k].strip() for k, h in enumerate(header)}) for line, cells in rows], header


def _int(path: str | Path, line: int, name: str, text: str, *, minimum: int | None = None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise InputFileError(str(path), f"{text!r} is not a whole number", line=line, field=name) from None
    if minimum is not None and value < minimum:
        raise InputFileError(str(path), f"{value} is below {minimum}", line=line, field=name)
    return value


def _float(path: str | Path, line: int, name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputFileError(str(path), f"{text!r} is not a number", line=line, field=name) from None
    if not math.isfinite(value):
        raise InputFileError(str(path), f"{text!r} is not a finite number", line=line, field=name)
    return value


def read_measurements_csv(path: str | Path) -> list[Sample]:
    """Every sample of a measurements CSV; raises InputFileError on the first bad field.

    One pass over the rows' cells by column position (a file of 10,000 sensors has some 300,000
    rows); a field that does not parse goes through ``_int`` / ``_float`` for the error."""
    # The rows and samples hold no reference cycles: the cyclic collector, which would walk the
    # growing lists again and again (0.7 s of 1.8 s at 285,000 rows), is paused while they are built.
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _measurements(path)
    finally:
        if was_enabled:
            gc.enable()


def _measurements(path: str | Path) -> list[Sample]:
    rows, header = _cell_rows(path, ("tx", "rx", "rssi"))
    column = {h: k for k, h in enumerate(header)}  # a repeated name: its last column, as in _rows
    at_tx, at_rx, at_rssi = column["tx"], column["rx"], column["rssi"]
    # A missing optional column reads the empty cell appended after the header's width.
    width = len(header)
    at_kind, at_t, at_round, at_seq, at_battery, at_power = (
        column.get(name, width) for name in ("kind", "t", "round", "seq", "battery_mv", "tx_power")
    )
    samples: list[Sample] = []
    for line, row in rows:
        cells = [*row[:width], ""]
        tx = _whole(path, line, "tx", cells[at_tx].strip())
        rx = _whole(path, line, "rx", cells[at_rx].strip())
        if tx == rx:
            raise InputFileError(
                str(path), f"tx and rx are both {tx}: a sensor cannot measure itself", line=line
            )
        rssi = _float(path, line, "rssi", cells[at_rssi].strip())
        kind = (cells[at_kind].strip() or "dbm").lower()
        if kind not in RSSI_KINDS:
            raise InputFileError(
                str(path), f"{kind!r} is not one of {', '.join(RSSI_KINDS)}", line=line, field="kind"
            )
        t_text = cells[at_t].strip()
        round_text, seq_text = cells[at_round].strip(), cells[at_seq].strip()
        battery_text, power_text = cells[at_battery].strip(), cells[at_power].strip()
        samples.append(
            Sample(
                tx,
                rx,
                rssi,
                kind,
                _int(path, line, "round", round_text) if round_text else None,
                _int(path, line, "seq", seq_text) if seq_text else None,
                _float(path, line, "t", t_text) if t_text else None,
                _int(path, line, "battery_mv", battery_text) if battery_text else None,
                _int(path, line, "tx_power", power_text) if power_text else None,
            )
        )
    if not samples:
        raise InputFileError(str(path), "no measurements after the header")
    return samples


def _whole(path: str | Path, line: int, name: str, text: str) -> int:
    """A sensor id: a whole number of at least 1 (``_int``'s errors)."""
    try:
        value = int(text)
    except ValueError:
        return _int(path, line, name, text, minimum=1)
    return value if value >= 1 else _int(path, line, name, text, minimum=1)


def _fmt(value: float | int | str | None) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return (
            repr(value) if not value.is_integer() else str(int(value)) if abs(value) < 1e15 else repr(value)
        )
    return str(value)


def write_measurements_csv(out: str | Path | IO[str], samples: Iterable[Sample]) -> None:
    """Write samples with every INTERFACE.md column (empty where unknown)."""

    def write(stream: IO[str]) -> None:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(MEASUREMENT_COLUMNS)
        for s in samples:
            writer.writerow(
                [
                    s.tx,
                    s.rx,
                    _fmt(s.rssi),
                    _fmt(s.round),
                    _fmt(s.seq),
                    _fmt(s.t),
                    s.kind,
                    _fmt(s.battery_mv),
                    _fmt(s.tx_power),
                ]
            )

    if isinstance(out, str | Path):
        with open(out, "w", encoding="utf-8", newline="") as stream:
            write(stream)
    else:
        write(out)


@dataclass(frozen=True, slots=True)
class PositionRow:
    id: int
    x: float
    y: float
    t: float | None = None


def read_positions_rows(path: str | Path) -> list[PositionRow]:
    """Every row of a positions CSV (``id,x,y`` and optionally ``t``)."""
    rows, _ = _rows(path, ("id", "x", "y"))
    out: list[PositionRow] = []
    for line, row in rows:
        t_text = row.get("t", "")
        out.append(
            PositionRow(
                id=_int(path, line, "id", row["id"], minimum=1),
                x=_float(path, line, "x", row["x"]),
                y=_float(path, line, "y", row["y"]),
                t=_float(path, line, "t", t_text) if t_text else None,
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
            cells = [str(r.id), _fmt(r.x), _fmt(r.y)]
            if with_t:
                cells.append(_fmt(r.t))
            writer.writerow(cells)

    if isinstance(out, str | Path):
        with open(out, "w", encoding="utf-8", newline="") as stream:
            write(stream)
    else:
        write(out)


def positions_rows(positions: Mapping[int, tuple[float, float]], t: float | None = None) -> list[PositionRow]:
    return [PositionRow(id=i, x=x, y=y, t=t) for i, (x, y) in sorted(positions.items())]


_CAL_KEYS = {"unit", "a", "b", "c", "sigma_db", "nodes"}
_NODE_KEYS = {"a", "b", "c", "tx_offset_db"}


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputFileError(where, f"must be a number, not {value!r}", field=key)
    if not math.isfinite(value):
        raise InputFileError(where, f"must be finite, not {value!r}", field=key)
    return float(value)


def calibration_from_dict(data: Mapping[str, Any], source: str = "calibration") -> Calibration:
    """A Calibration from the ``[calibration]`` table (or the same keys as JSON)."""
    unknown = set(data) - _CAL_KEYS
    if unknown:
        raise InputFileError(source, f"unknown key(s) {', '.join(sorted(unknown))}", field="calibration")
    unit = data.get("unit", "dbm")
    if unit not in RSSI_KINDS:
        raise InputFileError(source, f"{unit!r} is not one of dbm, adc", field="calibration.unit")
    a = _number(source, "calibration.a", data.get("a", -23.0))
    if a == 0.0:
        raise InputFileError(source, "a = 0 means RSSI does not depend on distance", field="calibration.a")
    b = _number(source, "calibration.b", data.get("b", 1.0))
    if b <= 0.0:
        raise InputFileError(source, f"b must be positive, not {b}", field="calibration.b")
    c = _number(source, "calibration.c", data.get("c", -37.7))
    sigma = _number(source, "calibration.sigma_db", data.get("sigma_db", 3.9))
    if sigma <= 0.0:
        raise InputFileError(source, f"sigma_db must be positive, not {sigma}", field="calibration.sigma_db")
    nodes: dict[int, NodeCalibration] = {}
    raw_nodes = data.get("nodes", {})
    if not isinstance(raw_nodes, Mapping):
        raise InputFileError(source, "must be a table of sensor ids", field="calibration.nodes")
    for key, entry in raw_nodes.items():
        try:
            node_id = int(key)
        except (TypeError, ValueError):
            raise InputFileError(source, f"{key!r} is not a sensor id", field="calibration.nodes") from None
        if node_id < 1:
            raise InputFileError(source, f"sensor id {node_id} is below 1", field="calibration.nodes")
        prefix = f"calibration.nodes.{node_id}"
        if not isinstance(entry, Mapping):
            raise InputFileError(source, "must be a table", field=prefix)
        bad = set(entry) - _NODE_KEYS
        if bad:
            raise InputFileError(source, f"unknown key(s) {', '.join(sorted(bad))}", field=prefix)
        vals = {k: _number(source, f"{prefix}.{k}", v) for k, v in entry.items()}
        if vals.get("a") == 0.0:
            raise InputFileError(source, "a = 0 means RSSI does not depend on distance", field=f"{prefix}.a")
        if "b" in vals and vals["b"] <= 0.0:
            raise InputFileError(source, "b must be positive", field=f"{prefix}.b")
        nodes[node_id] = NodeCalibration(
            a=vals.get("a"), b=vals.get("b"), c=vals.get("c"), tx_offset_db=vals.get("tx_offset_db", 0.0)
        )
    unit_value: Unit = "adc" if unit == "adc" else "dbm"
    return Calibration(unit=unit_value, a=a, b=b, c=c, sigma_db=sigma, nodes=nodes)


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The ``[calibration]`` table as plain values (the JSON of ``GET /api/v1/calibration``)."""
    out: dict[str, Any] = {"unit": cal.unit, "a": cal.a, "b": cal.b, "c": cal.c, "sigma_db": cal.sigma_db}
    if cal.nodes:
        nodes: dict[str, dict[str, float]] = {}
        for node_id, n in sorted(cal.nodes.items()):
            entry = {k: v for k, v in (("a", n.a), ("b", n.b), ("c", n.c)) if v is not None}
            if n.tx_offset_db:
                entry["tx_offset_db"] = n.tx_offset_db
            nodes[str(node_id)] = entry
        out["nodes"] = nodes
    return out


def parse_calibration_toml(text: str, source: str) -> Calibration:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputFileError(source, f"not valid TOML: {err}") from None
    table = doc.get("calibration")
    if not isinstance(table, Mapping):
        raise InputFileError(source, "no [calibration] table", field="calibration")
    return calibration_from_dict(table, source)


def read_calibration_toml(path: str | Path) -> Calibration:
    return parse_calibration_toml(_open_text(path), str(path))


def calibration_to_toml(cal: Calibration, comment: str | None = None) -> str:
    lines: list[str] = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    d = calibration_to_dict(cal)
    lines += [
        "[calibration]",
        f'unit = "{d["unit"]}"',
        f"a = {d['a']!r}",
        f"b = {d['b']!r}",
        f"c = {d['c']!r}",
        f"sigma_db = {d['sigma_db']!r}",
    ]
    for node_id, entry in d.get("nodes", {}).items():
        lines.append("")
        lines.append(f"[calibration.nodes.{node_id}]")
        lines += [f"{k} = {v!r}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


def write_calibration_toml(path: str | Path, cal: Calibration, comment: str | None = None) -> None:
    Path(path).write_text(calibration_to_toml(cal, comment), encoding="utf-8")
