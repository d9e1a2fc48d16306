"""The accounting of one fault run: what was sent, received, stored; the row of the table.

Definitions (docs/reliability.md repeats them):

- **sent**: samples the simulated relay wrote to the serial line (two per exchange of an
  RSSI_REPORT, counted at the simulator before any line noise; ``WireTap``).
- **received**: the daemon's own count of new samples it took from RSSI_REPORTs
  (``snapd_samples_total`` on /metrics: exchanges never seen before, both directions), read once
  the last round ended. It dies with the process, so after a SIGKILL it covers the last lifetime.
- **stored**: rows in the ``samples`` table of the daemon's SQLite file, read after the run.
- **foreign**: stored samples that match no sent exchange exactly (same wire round, sensors,
  seq and RSSI): a corrupted frame that got through. Must be 0.
"""

from __future__ import annotations

import sqlite3
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from benchmarks.reliability.wire import WireTap

DB_NAME = "snapd.sqlite3"

SampleKey = tuple[int, int, int, int, int]


@dataclass(frozen=True)
class StoredState:
    samples: dict[SampleKey, float]
    """{(wire round, active, tx, rx, seq): rssi}"""
    rows: int
    """Sample rows (equal to len(samples) unless a duplicate got in)."""
    integrity: str
    """``PRAGMA integrity_check``: "ok" or the first problem."""


def read_store(state_dir: Path) -> StoredState:
    """Every stored sample, read-only, with the file's integrity check."""
    uri = f"file:{state_dir / DB_NAME}?mode=ro"
    conn = sqlite3.connect(uri, uri=True)
    try:
        integrity = str(conn.execute("PRAGMA integrity_check").fetchone()[0])
        rows = conn.execute(
            "SELECT r.wire_id, s.active, s.tx, s.rx, s.seq, s.rssi FROM samples s JOIN rounds r ON s.round = r.id"
        ).fetchall()
    finally:
        conn.close()
    samples = {(int(w), int(a), int(tx), int(rx), int(q)): float(v) for w, a, tx, rx, q, v in rows}
    return StoredState(samples=samples, rows=len(rows), integrity=integrity)


@dataclass
class FaultResult:
    """One row of the fault table."""

    name: str
    command: str = ""
    rounds_started: int = 0
    rounds_complete: int = 0
    rounds_failed: int = 0
    sent: int = 0
    received: int | None = None
    stored: int = 0
    foreign: int = 0
    duplicates: int = 0
    integrity: str = "?"
    compared: int | None = None
    """The stored samples that ``received`` counts (the last lifetime's rounds); None: all."""
    recover_s: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    refused_ok: bool = False
    """A full disk: samples received while nothing can be written are refused (and the round
    fails ``store_failed``), so received may exceed stored, never the other way round."""
    checks: dict[str, bool] = field(default_factory=dict)
    """Scenario-specific expectations, by description."""
    notes: list[str] = field(default_factory=list)

    def settle(
        self, tap: WireTap | None, stored: StoredState, *, lifetime_rounds: set[int] | None = None
    ) -> None:
        """Fill in stored, foreign, duplicates and integrity from the store and the tap;
        ``lifetime_rounds``: the wire ids of the rounds that ``received`` saw (None: all)."""
        self.stored = stored.rows
        if lifetime_rounds is not None:
            self.compared = sum(1 for k in stored.samples if k[0] in lifetime_rounds)
        self.duplicates = stored.rows - len(stored.samples)
        self.integrity = stored.integrity
        if tap is not None:
            self.sent = tap.samples_sent
            sent = tap.sent_samples()
            self.foreign = sum(1 for k, v in stored.samples.items() if sent.get(k) != v)

    @property
    def recover_median_s(self) -> float | None:
        return statistics.median(self.recover_s) if self.recover_s else None

    @property
    def recover_max_s(self) -> float | None:
        return max(self.recover_s) if self.recover_s else None

    def problems(self) -> list[str]:
        """What breaks the suite's rules: nothing stored that was not sent, every received sample
        stored, no duplicates, an intact file."""
        out = [f"failed: {what}" for what, ok in self.checks.items() if not ok]
        if self.foreign:
            out.append(f"{self.foreign} stored samples were never sent")
        if self.duplicates:
            out.append(f"{self.duplicates} duplicate sample rows")
        if self.integrity != "ok":
            out.append(f"integrity_check: {self.integrity}")
        stored = self.stored if self.compared is None else self.compared
        refused = self.refused_ok and self.received is not None and self.received > stored
        if self.received is not None and self.received != stored and not refused:
            out.append(f"received {self.received} != stored {stored}")
        return out

    def row(self) -> list[str]:
        def sec(v: float | None) -> str:
            return "-" if v is None else f"{v:.2f}"

        return [
            self.name,
            f"{self.rounds_complete}/{self.rounds_started}",
            str(self.sent),
            "-" if self.received is None else str(self.received),
            str(self.stored) if self.compared is None else f"{self.stored} ({self.compared} last life)",
            str(self.foreign),
            sec(self.recover_median_s),
            sec(self.recover_max_s),
            self.integrity,
            f"{self.wall_s:.0f}",
            "; ".join(self.notes),
        ]


HEADER = [
    "fault",
    "rounds complete/started",
    "sent",
    "received",
    "stored",
    "foreign",
    "recover median s",
    "recover max s",
    "integrity",
    "wall s",
    "notes",
]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)
