"""The channel of every sample: migration 2 on a database made by schema version 1, the
identity (round, channel, active, tx, rx, seq), and a read-only open of a version 1 database."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from snapd.cli.main import main
from snapd.domain import Sample
from snapd.formats import read_measurements_csv
from snapd.store import DB_NAME, Store, schema


def version_1_database(state_dir: Path) -> None:
    """A database exactly as the first schema made it, with one round and two samples."""
    state_dir.mkdir()
    conn = sqlite3.connect(state_dir / DB_NAME, isolation_level=None)
    for statement in schema.MIGRATIONS[0]:
        conn.execute(statement)
    conn.execute("PRAGMA user_version = 1")
    conn.execute("INSERT INTO meta (key, value) VALUES ('round_counter', '1')")
    conn.execute(
        "INSERT INTO rounds (id, wire_id, state, created_at, polls, give_up, progress)"
        " VALUES (1, 1, 'complete', 100.0, 2, 0, '{}')"
    )
    for row_id, (tx, rx, rssi) in enumerate([(2, 1, -51.0), (1, 2, -52.0)], start=7):
        conn.execute(
            "INSERT INTO samples (id, round, active, tx, rx, seq, rssi, kind, t, battery_mv, tx_power)"
            " VALUES (?, 1, 1, ?, ?, 0, ?, 'dbm', 5.0, 3000, 15)",
            (row_id, tx, rx, rssi),
        )
    conn.close()


def test_a_version_1_database_is_migrated_with_its_samples_and_ids(tmp_path: Path) -> None:
    state = tmp_path / "state"
    version_1_database(state)
    with Store.open(state) as store:
        assert schema.schema_version(store._db.conn) == schema.SCHEMA_VERSION == 2
        rows = store._db.conn.execute("SELECT id, tx, rx, rssi, channel FROM samples ORDER BY id").fetchall()
        assert [tuple(r) for r in rows] == [(7, 2, 1, -51.0, 0), (8, 1, 2, -52.0, 0)]
        samples = list(store.iter_samples(1))
        assert [(s.tx, s.rx, s.rssi, s.battery_mv, s.tx_power, s.channel) for s in samples] == [
            (2, 1, -51.0, 3000, 15, None),
            (1, 2, -52.0, 3000, 15, None),
        ]
        # the old identity still deduplicates a sample without a channel
        assert store.add_samples(1, 1, [Sample(2, 1, -51.0, seq=0, t=5.0)]) == []
        assert store.count_samples(1) == 2


def test_the_channel_belongs_to_a_samples_identity(tmp_path: Path) -> None:
    with Store.open(tmp_path) as store:
        r = store.create_round(polls=1, give_up=0)
        one = [Sample(2, 1, -50.0, seq=0, t=1.0, channel=11), Sample(1, 2, -51.0, seq=0, t=1.0, channel=11)]
        other = [Sample(2, 1, -58.0, seq=0, t=9.0, channel=12), Sample(1, 2, -57.0, seq=0, t=9.0, channel=12)]
        assert len(store.add_samples(r.id, 1, one)) == 2
        assert len(store.add_samples(r.id, 1, other)) == 2  # the same exchange on another channel
        assert store.add_samples(r.id, 1, one) == []  # a repeated report of channel 11
        assert [(s.rssi, s.channel) for s in store.iter_samples(r.id)] == [
            (-50.0, 11),
            (-51.0, 11),
            (-58.0, 12),
            (-57.0, 12),
        ]


def test_export_reads_a_version_1_database_read_only_without_migrating_it(tmp_path: Path) -> None:
    state = tmp_path / "state"
    version_1_database(state)
    out = tmp_path / "r1.csv"
    assert main(["export", "1", "--state-dir", str(state), "-o", str(out)]) == 0
    assert out.read_text().splitlines()[0] == "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power,active"
    assert [(s.tx, s.rssi, s.channel) for s in read_measurements_csv(out)] == [
        (2, -51.0, None),
        (1, -52.0, None),
    ]
    conn = sqlite3.connect(state / DB_NAME)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1  # still version 1
    conn.close()


def test_export_writes_the_channel_column_when_samples_have_one(tmp_path: Path) -> None:
    with Store.open(tmp_path / "state") as store:
        r = store.create_round(polls=1, give_up=0)
        store.add_samples(r.id, 1, [Sample(2, 1, -50.0, seq=0, t=1.0, channel=26)])
        store.add_samples(r.id, 1, [Sample(2, 1, -55.0, seq=0, t=2.0, channel=11)])
    out = tmp_path / "r.csv"
    assert main(["export", "1", "--state-dir", str(tmp_path / "state"), "-o", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert lines[0] == "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power,channel,active"
    assert [s.channel for s in read_measurements_csv(out)] == [26, 11]
