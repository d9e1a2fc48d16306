"""The measurements CSV: one RSSI sample a row (docs/formats.md)."""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO

from snapd import collector
from snapd.domain import Sample
from snapd.errors import InputFileError
from snapd.formats.cells import cell_rows, float_cell, format_cell, int_cell, whole_cell, write_to

RSSI_KINDS = ("dbm", "adc")
MEASUREMENT_COLUMNS = ("tx", "rx", "rssi", "round", "seq", "t", "kind", "battery_mv", "tx_power")
CHANNEL_COLUMN = "channel"
"""Optional: the radio channel a sample was measured on, an integer label from 1 (never 0).
Written only when a sample has one, so single-channel files stay as they were."""
ACTIVE_COLUMN = "active"
"""Optional: the active sensor of the sweep that measured a sample (its tx or its rx), part of the
sample's identity (``domain.sample_key``). Written only when a sample has one."""


def read_measurements_csv(path: str | Path) -> list[Sample]:
    """Every sample of a measurements CSV; raises InputFileError on the first bad field.

    One pass over the rows' cells by column position (a file of 10,000 sensors has some 300,000
    rows); a field that does not parse goes through ``_int`` / ``_float`` for the error."""
    # The rows and samples hold no reference cycles: the cyclic collector, which would walk the
    # growing lists again and again (0.7 s of 1.8 s at 285,000 rows), is paused while they are built.
    with collector.paused():
        return _measurements(path)


def _measurements(path: str | Path) -> list[Sample]:
    rows, header = cell_rows(path, ("tx", "rx", "rssi"))
    column = {h: k for k, h in enumerate(header)}  # a repeated name: its last column, as in _rows
    at_tx, at_rx, at_rssi = column["tx"], column["rx"], column["rssi"]
    # A missing optional column reads the empty cell appended after the header's width.
    width = len(header)
    at_kind, at_t, at_round, at_seq, at_battery, at_power, at_channel, at_active = (
        column.get(name, width)
        for name in ("kind", "t", "round", "seq", "battery_mv", "tx_power", CHANNEL_COLUMN, ACTIVE_COLUMN)
    )
    samples: list[Sample] = []
    for line, row in rows:
        cells = [*row[:width], ""]
        tx = whole_cell(path, line, "tx", cells[at_tx].strip())
        rx = whole_cell(path, line, "rx", cells[at_rx].strip())
        if tx == rx:
            raise InputFileError(
                str(path), f"tx and rx are both {tx}: a sensor cannot measure itself", line=line
            )
        rssi = float_cell(path, line, "rssi", cells[at_rssi].strip())
        kind = (cells[at_kind].strip() or "dbm").lower()
        if kind not in RSSI_KINDS:
            raise InputFileError(
                str(path), f"{kind!r} is not one of {', '.join(RSSI_KINDS)}", line=line, field="kind"
            )
        t_text = cells[at_t].strip()
        round_text, seq_text = cells[at_round].strip(), cells[at_seq].strip()
        battery_text, power_text = cells[at_battery].strip(), cells[at_power].strip()
        channel_text = cells[at_channel].strip()
        active_text = cells[at_active].strip()
        active = whole_cell(path, line, ACTIVE_COLUMN, active_text) if active_text else None
        if active is not None and active not in (tx, rx):
            raise InputFileError(
                str(path),
                f"active is {active}: the sweep's sensor must be tx or rx",
                line=line,
                field=ACTIVE_COLUMN,
            )
        samples.append(
            Sample(
                tx,
                rx,
                rssi,
                kind,
                int_cell(path, line, "round", round_text) if round_text else None,
                int_cell(path, line, "seq", seq_text) if seq_text else None,
                float_cell(path, line, "t", t_text) if t_text else None,
                int_cell(path, line, "battery_mv", battery_text) if battery_text else None,
                int_cell(path, line, "tx_power", power_text) if power_text else None,
                _channel(path, line, channel_text) if channel_text else None,
                active,
            )
        )
    if not samples:
        raise InputFileError(str(path), "no measurements after the header")
    return samples


def _channel(path: str | Path, line: int, text: str) -> int:
    value = int_cell(path, line, CHANNEL_COLUMN, text)
    if value < 1:
        raise InputFileError(
            str(path), f"{value} is not a channel label (labels start at 1)", line=line, field=CHANNEL_COLUMN
        )
    return value


def write_measurements_csv(out: str | Path | IO[str], samples: Iterable[Sample]) -> None:
    """Write samples with every column of docs/formats.md (empty where unknown); the ``channel``
    and ``active`` columns only when some sample has one."""
    rows: Sequence[Sample] = samples if isinstance(samples, Sequence) else list(samples)
    channel = any(s.channel is not None for s in rows)
    active = any(s.active is not None for s in rows)
    header = (
        *MEASUREMENT_COLUMNS,
        *((CHANNEL_COLUMN,) if channel else ()),
        *((ACTIVE_COLUMN,) if active else ()),
    )

    def write(stream: IO[str]) -> None:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(header)
        for s in rows:
            cells = [
                s.tx,
                s.rx,
                format_cell(s.rssi),
                format_cell(s.round),
                format_cell(s.seq),
                format_cell(s.t),
                s.kind,
                format_cell(s.battery_mv),
                format_cell(s.tx_power),
            ]
            if channel:
                cells.append(format_cell(s.channel))
            if active:
                cells.append(format_cell(s.active))
            writer.writerow(cells)

    write_to(out, write)
