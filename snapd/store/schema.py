"""The database schema as numbered migrations; ``PRAGMA user_version`` is the version applied.

Migration k (1-based) takes a database from version k - 1 to k. Never edit a released migration:
append a new one. Each runs in one transaction together with its ``user_version`` bump.
"""

from __future__ import annotations

import sqlite3

MIGRATIONS: tuple[tuple[str, ...], ...] = (
    # 1: the first schema.
    (
        # Key-value state that must survive restarts: the round counter, the calibration and the
        # anchors in use (JSON).
        """CREATE TABLE meta (
            key TEXT PRIMARY KEY,
            value TEXT NOT NULL
        ) STRICT""",
        """CREATE TABLE rounds (
            id INTEGER PRIMARY KEY,
            wire_id INTEGER NOT NULL CHECK (wire_id BETWEEN 1 AND 65535),
            state TEXT NOT NULL
                CHECK (state IN ('pending', 'running', 'complete', 'stopped', 'failed')),
            reason TEXT,
            created_at REAL NOT NULL,
            started_at REAL,
            ended_at REAL,
            polls INTEGER NOT NULL,
            give_up INTEGER NOT NULL,
            tx_power INTEGER,
            continuous INTEGER NOT NULL DEFAULT 0,
            progress TEXT NOT NULL DEFAULT '{}',
            calibration TEXT
        ) STRICT""",
        # One row per directed RSSI sample. An exchange (round, active, peer, seq) gives two rows,
        # peer -> active and active -> peer; ``active`` belongs to the identity because in one round
        # A's sweep and B's sweep both produce (tx=A, rx=B, seq=s).
        """CREATE TABLE samples (
            id INTEGER PRIMARY KEY,
            round INTEGER NOT NULL REFERENCES rounds (id),
            active INTEGER NOT NULL,
            tx INTEGER NOT NULL,
            rx INTEGER NOT NULL,
            seq INTEGER NOT NULL,
            rssi REAL NOT NULL,
            kind TEXT NOT NULL CHECK (kind IN ('dbm', 'adc')),
            t REAL NOT NULL,
            battery_mv INTEGER,
            tx_power INTEGER,
            UNIQUE (round, active, tx, rx, seq)
        ) STRICT""",
        """CREATE TABLE nodes (
            id INTEGER PRIMARY KEY,
            last_seen REAL,
            battery_mv INTEGER,
            rssi_kind TEXT NOT NULL DEFAULT 'dbm',
            tx_power INTEGER,
            state TEXT NOT NULL DEFAULT 'unknown',
            fw_version INTEGER,
            relay INTEGER NOT NULL DEFAULT 0,
            warning TEXT
        ) STRICT""",
        # The positions JSON of a round: 'streaming' (the latest recursive estimate) and 'final'.
        """CREATE TABLE positions (
            round INTEGER NOT NULL REFERENCES rounds (id),
            stage TEXT NOT NULL CHECK (stage IN ('streaming', 'final')),
            updated_at REAL NOT NULL,
            body TEXT NOT NULL,
            PRIMARY KEY (round, stage)
        ) STRICT""",
    ),
    # 2: the radio channel of every sample (docs/protocol.md section 10). A sample's identity
    # gains the channel: one round measures an exchange (active, peer, seq) once per channel.
    # 0 is "not recorded" (every sample of a version 1 database; channel labels start at 1).
    # SQLite cannot change a UNIQUE constraint in place: the table is rebuilt, rows and ids kept.
    (
        """CREATE TABLE samples_2 (
            id INTEGER PRIMARY KEY,
            round INTEGER NOT NULL REFERENCES rounds (id),
            active INTEGER NOT NULL,
            tx INTEGER NOT NULL,
            rx INTEGER NOT NULL,
            seq INTEGER NOT NULL,
            rssi REAL NOT NULL,
            kind TEXT NOT NULL CHECK (kind IN ('dbm', 'adc')),
            t REAL NOT NULL,
            battery_mv INTEGER,
            tx_power INTEGER,
            channel INTEGER NOT NULL DEFAULT 0 CHECK (channel >= 0),
            UNIQUE (round, channel, active, tx, rx, seq)
        ) STRICT""",
        """INSERT INTO samples_2 (id, round, active, tx, rx, seq, rssi, kind, t, battery_mv, tx_power)
            SELECT id, round, active, tx, rx, seq, rssi, kind, t, battery_mv, tx_power FROM samples""",
        "DROP TABLE samples",
        "ALTER TABLE samples_2 RENAME TO samples",
        # The channels a round measures (a JSON list of labels; NULL: the one it was on).
        "ALTER TABLE rounds ADD COLUMN channels TEXT",
    ),
)

SCHEMA_VERSION = len(MIGRATIONS)
READABLE_VERSIONS = (1, SCHEMA_VERSION)
"""What a read-only open (``snapd export``, which must not migrate) can read: a version 1
database has no channel column, and its samples read as channel None."""


def schema_version(conn: sqlite3.Connection) -> int:
    row = conn.execute("PRAGMA user_version").fetchone()
    return int(row[0])


def migrate(conn: sqlite3.Connection) -> int:
    """Apply every missing migration (the connection must be in autocommit mode); the version."""
    version = schema_version(conn)
    while version < SCHEMA_VERSION:
        conn.execute("BEGIN IMMEDIATE")
        try:
            # Re-read under the write lock: another process may have migrated meanwhile.
            version = schema_version(conn)
            if version < SCHEMA_VERSION:
                for statement in MIGRATIONS[version]:
                    conn.execute(statement)
                version += 1
                conn.execute(f"PRAGMA user_version = {version:d}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
    return version
