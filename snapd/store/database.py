"""``Store``: the daemon's SQLite database in the state directory (WAL, migrated at open).

One ``Store`` is one connection, used from one thread at a time (``AsyncStore`` gives it a thread
of its own). Every write method commits before it returns: a sample that ``add_samples`` returns
is on disk (``synchronous=FULL``), so nothing downstream ever sees a sample a crash could lose.
SQLite failures become ``StoreError`` naming the database file; a state directory that cannot be
opened or created is a ``ConfigError`` naming ``store.state_dir``.
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import IO, Any, TypeVar

from snapd.domain import Anchor, NodeInfo, Positions, Round, RoundProgress, RoundState, Sample
from snapd.estimator import Calibration

# The positions JSON has one writer and one reader (snapd.formats): the store keeps what the API serves.
from snapd.formats import positions_from_json, positions_to_json, write_measurements_csv
from snapd.store import codec
from snapd.store.connection import DB_NAME, Database, StoreError

__all__ = ["DB_NAME", "RESTARTED", "Store", "StoreError", "wire_id"]

WIRE_ID_MAX = 65535
RESTARTED = "restarted"

T = TypeVar("T")

_ROUND_COLUMNS_1 = (
    "id, wire_id, state, reason, created_at, started_at, ended_at, polls, give_up, tx_power,"
    " continuous, progress"
)
_ROUND_COLUMNS = _ROUND_COLUMNS_1 + ", channels"
_SAMPLE_COLUMNS = "id, round, active, tx, rx, rssi, kind, seq, t, battery_mv, tx_power, channel"
_SAMPLE_COLUMNS_1 = "id, round, active, tx, rx, rssi, kind, seq, t, battery_mv, tx_power, 0 AS channel"
"""A version 1 database opened read-only (not migrated): it recorded no channel."""
_NO_ROUND_ABOVE = 2**63 - 1  # SQLite's largest integer: "below it" is every round


def wire_id(round_id: int) -> int:
    """docs/protocol.md section 7: the n-th round goes on the wire as ((n - 1) mod 65535) + 1."""
    return (round_id - 1) % WIRE_ID_MAX + 1


class Store:
    """The tables. Construct with ``Store.open(state_dir)``; ``close()`` when done."""

    def __init__(self, db: Database) -> None:
        self._db = db
        self.path = db.path
        self.readonly = db.readonly
        self._sample_columns = _SAMPLE_COLUMNS if db.version >= 2 else _SAMPLE_COLUMNS_1
        self._round_columns = _ROUND_COLUMNS if db.version >= 2 else _ROUND_COLUMNS_1 + ", NULL AS channels"
        self.interrupted: list[int] = []  # rounds marked failed ("restarted") at this open

    @classmethod
    def open(cls, state_dir: str | Path, *, readonly: bool = False, busy_timeout_s: float = 5.0) -> Store:
        """Open ``state_dir/snapd.sqlite3`` (see ``Database.open``).

        A writable open marks every round left pending or running by a previous process as
        failed with reason ``restarted`` (listed in ``interrupted``).
        """
        store = cls(Database.open(state_dir, readonly=readonly, busy_timeout_s=busy_timeout_s))
        if not readonly:
            try:
                store.interrupted = store._fail_interrupted()
            except BaseException:
                store.close()
                raise
        return store

    def close(self) -> None:
        self._db.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _write(self, work: Callable[[sqlite3.Connection], T]) -> T:
        return self._db.write(work)

    def _read(self, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
        return self._db.read(sql, params)

    def _fail_interrupted(self) -> list[int]:
        def work(conn: sqlite3.Connection) -> list[int]:
            rows = conn.execute(
                "UPDATE rounds SET state = 'failed', reason = ?, ended_at = ?"
                " WHERE state IN ('pending', 'running') RETURNING id",
                (RESTARTED, time.time()),
            ).fetchall()
            return sorted(int(r[0]) for r in rows)

        return self._write(work)

    # -- meta -----------------------------------------------------------------------------

    def _get_meta(self, key: str) -> str | None:
        rows = self._read("SELECT value FROM meta WHERE key = ?", (key,))
        return str(rows[0]["value"]) if rows else None

    def _set_meta(self, key: str, value: str) -> None:
        self._write(
            lambda conn: conn.execute(
                "INSERT INTO meta (key, value) VALUES (?, ?)"
                " ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                (key, value),
            )
        )

    def get_calibration(self) -> Calibration | None:
        text = self._get_meta("calibration")
        return None if text is None else codec.calibration_from_json(text, f"{self.path}: calibration")

    def set_calibration(self, calibration: Calibration) -> None:
        self._set_meta("calibration", codec.calibration_to_json(calibration))

    def clear_calibration(self) -> None:
        """Forget the stored calibration (the next start uses the file, scenario or default)."""
        self._write(lambda conn: conn.execute("DELETE FROM meta WHERE key = 'calibration'"))

    def get_anchors(self) -> list[Anchor] | None:
        """The anchors in use; None if never set (an empty list means: set to none)."""
        text = self._get_meta("anchors")
        return None if text is None else codec.anchors_from_json(text)

    def set_anchors(self, anchors: Sequence[Anchor]) -> None:
        self._set_meta("anchors", codec.anchors_to_json(anchors))

    # -- rounds ---------------------------------------------------------------------------

    def create_round(
        self,
        *,
        polls: int,
        give_up: int,
        tx_power: int | None = None,
        continuous: bool = False,
        calibration: Calibration | None = None,
        channels: Sequence[int] = (),
    ) -> Round:
        """A new pending round numbered from the persistent counter (never reused).

        Its passes take one wire id each from a second persistent counter (docs/protocol.md
        section 10.3): a round of K channels takes K consecutive ids, its ``wire_id`` the first.
        While every round has one pass the two counters go together, so the wire id is
        ``wire_id(number)`` as it always was."""

        def work(conn: sqlite3.Connection) -> int:
            row = conn.execute("SELECT value FROM meta WHERE key = 'round_counter'").fetchone()
            last_in_rounds = conn.execute("SELECT coalesce(max(id), 0) FROM rounds").fetchone()[0]
            # max() guards against a counter older than the rounds (a restored meta table).
            number = max(int(row[0]) if row else 0, int(last_in_rounds)) + 1
            wire_row = conn.execute("SELECT value FROM meta WHERE key = 'wire_counter'").fetchone()
            used = max(int(wire_row[0]) if wire_row else 0, number - 1)
            for key, value in (("round_counter", number), ("wire_counter", used + max(1, len(channels)))):
                conn.execute(
                    "INSERT INTO meta (key, value) VALUES (?, ?)"
                    " ON CONFLICT (key) DO UPDATE SET value = excluded.value",
                    (key, str(value)),
                )
            conn.execute(
                "INSERT INTO rounds (id, wire_id, state, created_at, polls, give_up, tx_power,"
                " continuous, calibration, channels) VALUES (?, ?, 'pending', ?, ?, ?, ?, ?, ?, ?)",
                (
                    number,
                    wire_id(used + 1),
                    time.time(),
                    polls,
                    give_up,
                    tx_power,
                    int(continuous),
                    None if calibration is None else codec.calibration_to_json(calibration),
                    json.dumps(list(channels)) if channels else None,
                ),
            )
            return number

        created = self.get_round(self._write(work))
        assert created is not None  # inserted in the committed transaction above
        return created

    def update_round(
        self,
        round_id: int,
        *,
        state: RoundState | None = None,
        reason: str | None = None,
        progress: RoundProgress | None = None,
        tx_power: int | None = None,
        started_at: datetime | None = None,
    ) -> Round:
        """Change what is given; entering RUNNING stamps ``started_at`` once (``started_at`` if
        given: the time the caller already showed), a final state ``ended_at``."""
        sets: list[str] = []
        params: list[Any] = []
        now = time.time()
        if state is not None:
            sets.append("state = ?")
            params.append(state.value)
            if state is RoundState.RUNNING or started_at is not None:
                sets.append("started_at = coalesce(started_at, ?)")
                params.append(now if started_at is None else codec.to_epoch(started_at))
            if state.final:
                sets.append("ended_at = coalesce(ended_at, ?)")
                params.append(now)
        if reason is not None:
            sets.append("reason = ?")
            params.append(reason)
        if progress is not None:
            sets.append("progress = ?")
            params.append(codec.progress_to_json(progress))
        if tx_power is not None:
            sets.append("tx_power = ?")
            params.append(tx_power)
        if sets:
            sql = f"UPDATE rounds SET {', '.join(sets)} WHERE id = ?"
            changed = self._write(lambda conn: conn.execute(sql, (*params, round_id)).rowcount)
            if not changed:
                raise StoreError(f"{self.path}: no round {round_id}")
        updated = self.get_round(round_id)
        if updated is None:
            raise StoreError(f"{self.path}: no round {round_id}")
        return updated

    @staticmethod
    def _round(row: sqlite3.Row) -> Round:
        return Round(
            id=int(row["id"]),
            state=RoundState(row["state"]),
            wire_id=int(row["wire_id"]),
            reason=row["reason"],
            progress=codec.progress_from_json(row["progress"]),
            polls=int(row["polls"]),
            give_up=int(row["give_up"]),
            tx_power=row["tx_power"],
            continuous=bool(row["continuous"]),
            started_at=codec.from_epoch(row["started_at"]),
            ended_at=codec.from_epoch(row["ended_at"]),
            channels=tuple(json.loads(row["channels"])) if row["channels"] else (),
        )

    def get_round(self, round_id: int) -> Round | None:
        rows = self._read(f"SELECT {self._round_columns} FROM rounds WHERE id = ?", (round_id,))
        return self._round(rows[0]) if rows else None

    def list_rounds(self, limit: int = 1000) -> list[Round]:
        """The newest ``limit`` rounds, newest first."""
        return self.rounds_page(None, limit)[0]

    def rounds_page(self, before: int | None, limit: int) -> tuple[list[Round], int | None]:
        """Up to ``limit`` rounds numbered below ``before`` (None: from the newest), newest first,
        and the next cursor: the last round's id when older rounds remain, else None."""
        rows = self._read(
            f"SELECT {self._round_columns} FROM rounds WHERE id < ? ORDER BY id DESC LIMIT ?",
            (_NO_ROUND_ABOVE if before is None else before, limit + 1),
        )
        page = rows[:limit]
        cursor = int(page[-1]["id"]) if len(rows) > limit else None
        return [self._round(r) for r in page], cursor

    def count_rounds(self) -> int:
        return int(self._read("SELECT count(*) AS n FROM rounds")[0]["n"])

    def round_counter(self) -> int:
        """The number of the last round created (0 before the first)."""
        value = self._get_meta("round_counter")
        return int(value) if value is not None else 0

    def round_calibration(self, round_id: int) -> Calibration | None:
        """The calibration recorded with the round (for replay), if any."""
        rows = self._read("SELECT calibration FROM rounds WHERE id = ?", (round_id,))
        if not rows or rows[0]["calibration"] is None:
            return None
        return codec.calibration_from_json(rows[0]["calibration"], f"{self.path}: round {round_id}")

    # -- samples --------------------------------------------------------------------------

    def add_samples(self, round_id: int, active: int, samples: Sequence[Sample]) -> list[Sample]:
        """Store the samples of one report from sensor ``active``, in one transaction.

        Returns those newly inserted, with ``round`` (and ``t``, if missing: now) filled in; a
        sample already stored is left out (the unique key (round, channel, active, tx, rx, seq) is
        ``domain.sample_key``'s, here as the guarantee), so a duplicate report never counts twice.
        Every sample needs a ``seq``.
        """
        now = time.time()
        prepared = []
        for s in samples:
            if s.seq is None:
                raise ValueError(f"sample {s.tx} -> {s.rx} has no seq: its exchange cannot be identified")
            prepared.append(replace(s, round=round_id, t=now if s.t is None else s.t, active=active))

        def work(conn: sqlite3.Connection) -> list[Sample]:
            fresh: list[Sample] = []
            for s in prepared:
                cursor = conn.execute(
                    "INSERT INTO samples (round, active, tx, rx, seq, rssi, kind, t, battery_mv, tx_power,"
                    " channel) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                    (
                        round_id,
                        active,
                        s.tx,
                        s.rx,
                        s.seq,
                        s.rssi,
                        s.kind,
                        s.t,
                        s.battery_mv,
                        s.tx_power,
                        s.channel or 0,
                    ),
                )
                if cursor.rowcount == 1:
                    fresh.append(s)
            return fresh

        return self._write(work)

    def count_samples(self, round_id: int) -> int:
        return int(self._read("SELECT count(*) AS n FROM samples WHERE round = ?", (round_id,))[0]["n"])

    @staticmethod
    def _sample(row: sqlite3.Row) -> Sample:
        return Sample(
            tx=int(row["tx"]),
            rx=int(row["rx"]),
            rssi=float(row["rssi"]),
            kind=str(row["kind"]),
            round=int(row["round"]),
            seq=int(row["seq"]),
            t=float(row["t"]),
            battery_mv=row["battery_mv"],
            tx_power=row["tx_power"],
            channel=int(row["channel"]) or None,
            active=int(row["active"]),
        )

    def samples_page(self, round_id: int, after: int | None, limit: int) -> tuple[list[Sample], int | None]:
        """Up to ``limit`` samples stored after the cursor (storage order) and the next cursor
        (None when this page reaches the end). A cursor is a sample's row id."""
        rows = self._read(
            f"SELECT {self._sample_columns} FROM samples WHERE round = ? AND id > ? ORDER BY id LIMIT ?",
            (round_id, after or 0, limit + 1),
        )
        page = rows[:limit]
        cursor = int(page[-1]["id"]) if len(rows) > limit else None
        return [self._sample(r) for r in page], cursor

    def iter_samples(self, round_id: int, *, batch: int = 5000) -> Iterator[Sample]:
        """Replay: every sample of the round in the order it was stored."""
        after: int | None = None
        while True:
            page, after = self.samples_page(round_id, after, batch)
            yield from page
            if after is None:
                return

    def export_csv(self, round_id: int, out: str | Path | IO[str]) -> int:
        """Write the round as measurements CSV; the number of samples. StoreError if unknown."""
        if self.get_round(round_id) is None:
            raise StoreError(f"{self.path}: no round {round_id}")
        samples = list(self.iter_samples(round_id))
        write_measurements_csv(out, samples)
        return len(samples)

    # -- nodes and positions --------------------------------------------------------------

    def upsert_node(self, node: NodeInfo) -> None:
        self._write(
            lambda conn: conn.execute(
                "INSERT INTO nodes (id, last_seen, battery_mv, rssi_kind, tx_power, state, fw_version,"
                " relay, warning) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (id) DO UPDATE SET"
                " last_seen = excluded.last_seen, battery_mv = excluded.battery_mv,"
                " rssi_kind = excluded.rssi_kind, tx_power = excluded.tx_power, state = excluded.state,"
                " fw_version = excluded.fw_version, relay = excluded.relay, warning = excluded.warning",
                (
                    node.id,
                    codec.to_epoch(node.last_seen),
                    node.battery_mv,
                    node.rssi_kind,
                    node.tx_power,
                    node.state,
                    node.fw_version,
                    int(node.relay),
                    node.warning,
                ),
            )
        )

    def nodes(self) -> list[NodeInfo]:
        rows = self._read(
            "SELECT id, last_seen, battery_mv, rssi_kind, tx_power, state, fw_version, relay, warning"
            " FROM nodes ORDER BY id"
        )
        return [
            NodeInfo(
                id=int(r["id"]),
                last_seen=codec.from_epoch(r["last_seen"]),
                battery_mv=r["battery_mv"],
                rssi_kind="adc" if r["rssi_kind"] == "adc" else "dbm",
                tx_power=r["tx_power"],
                state=codec.node_state(str(r["state"])),
                fw_version=r["fw_version"],
                relay=bool(r["relay"]),
                warning=r["warning"],
            )
            for r in rows
        ]

    def save_positions(self, round_id: int, positions: Positions) -> None:
        """Store the round's positions under their stage (``streaming`` or ``final``)."""
        if positions.stage not in ("streaming", "final"):
            raise ValueError(f"positions of stage {positions.stage!r} are not stored")
        body = positions_to_json(replace(positions, round=round_id))
        updated = codec.to_epoch(positions.updated_at) or time.time()
        self._write(
            lambda conn: conn.execute(
                "INSERT INTO positions (round, stage, updated_at, body) VALUES (?, ?, ?, ?)"
                " ON CONFLICT (round, stage) DO UPDATE SET updated_at = excluded.updated_at,"
                " body = excluded.body",
                (round_id, positions.stage, updated, body),
            )
        )

    def get_positions(self, round_id: int, stage: str = "final") -> Positions | None:
        rows = self._read("SELECT body FROM positions WHERE round = ? AND stage = ?", (round_id, stage))
        return positions_from_json(rows[0]["body"]) if rows else None

    def latest_positions(self) -> Positions | None:
        """The most recent positions of any round (to show at start-up)."""
        rows = self._read("SELECT body FROM positions ORDER BY updated_at DESC, round DESC LIMIT 1")
        return positions_from_json(rows[0]["body"]) if rows else None
