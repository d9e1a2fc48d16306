"""The database file: opening, checks, migration, transactions, and errors that name the file.

``Database`` wraps one ``sqlite3`` connection in autocommit mode; ``write`` runs a unit of work
in one ``BEGIN IMMEDIATE`` transaction, committed before it returns. ``synchronous=FULL``: a
committed transaction survives a power cut too, not only a crash of the process.
"""

from __future__ import annotations

import os
import sqlite3
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from snapd.errors import ConfigError, SnapdError
from snapd.store.schema import READABLE_VERSIONS, SCHEMA_VERSION, migrate, schema_version

DB_NAME = "snapd.sqlite3"

T = TypeVar("T")


class StoreError(SnapdError):
    """A database operation failed (disk full, read-only, corrupt); the message names the file."""


def _explain(err: sqlite3.Error) -> str:
    text = str(err)
    if "readonly" in text or "read-only" in text:
        return f"the database is read-only ({text})"
    if "disk is full" in text or "disk I/O" in text:
        return f"no space left or an I/O error ({text})"
    if "not a database" in text or "malformed" in text:
        return f"not a snapd database or corrupt ({text})"
    return text


def _read_only_mount(directory: Path) -> bool:
    try:
        return bool(os.statvfs(directory).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def _read_only_dir(directory: Path) -> bool:
    """True if nothing can be created in the directory (read-only mount or no write permission)."""
    try:
        return _read_only_mount(directory) or not os.access(directory, os.W_OK)
    except OSError:
        return False


class Database:
    """One connection to ``state_dir/snapd.sqlite3``; use from one thread at a time."""

    def __init__(self, conn: sqlite3.Connection, path: Path, *, readonly: bool) -> None:
        self.conn = conn
        self.path = path
        self.readonly = readonly
        self.version = SCHEMA_VERSION
        """The schema version in use (a read-only open of an older database keeps its own)."""

    @classmethod
    def open(cls, state_dir: str | Path, *, readonly: bool = False, busy_timeout_s: float = 5.0) -> Database:
        """Open it (creating the directory and migrating unless ``readonly``); ConfigError
        naming ``store.state_dir`` and the path if that is impossible."""
        directory = Path(state_dir)
        path = directory / DB_NAME
        if readonly:
            if not path.is_file():
                raise ConfigError(f"store.state_dir: {directory}: no snapd database ({DB_NAME}) there")
        else:
            try:
                directory.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise ConfigError(
                    f"store.state_dir: {directory}: cannot create it ({err.strerror or err})"
                ) from None
            # SQLite opens an existing file read-only without a word when it cannot write it;
            # the first write would fail much later, so refuse here, naming the setting.
            if _read_only_dir(directory):
                raise ConfigError(f"store.state_dir: {path}: the state directory is read-only")
            if path.exists() and not os.access(path, os.W_OK):
                raise ConfigError(f"store.state_dir: {path}: the database file is read-only")
        try:
            uri = f"file:{path}?mode=ro" if readonly else f"file:{path}?mode=rwc"
            if readonly and _read_only_mount(directory):
                # A WAL reader must create the -shm file, which it cannot on a read-only mount;
                # nothing can write the database there either, so reading it as immutable is safe.
                uri += "&immutable=1"
            # isolation_level=None: transactions are explicit (BEGIN ... COMMIT) below.
            conn = sqlite3.connect(
                uri, uri=True, isolation_level=None, timeout=busy_timeout_s, check_same_thread=False
            )
        except sqlite3.Error as err:
            raise ConfigError(f"store.state_dir: {path}: cannot open the database ({err})") from None
        try:
            db = cls(conn, path, readonly=readonly)
            db._prepare()
        except sqlite3.Error as err:
            conn.close()
            problem = _explain(err)
            if not readonly and _read_only_dir(directory):
                problem = f"the state directory is read-only ({err})"
            raise ConfigError(f"store.state_dir: {path}: {problem}") from None
        except BaseException:
            conn.close()
            raise
        return db

    def _prepare(self) -> None:
        conn = self.conn
        conn.row_factory = sqlite3.Row
        conn.execute("PRAGMA foreign_keys = ON")
        if self.readonly:
            version = schema_version(conn)
            if version not in READABLE_VERSIONS:
                raise ConfigError(
                    f"store.state_dir: {self.path}: schema version {version}, this snapd reads"
                    f" {', '.join(map(str, READABLE_VERSIONS))} (run the daemon of this version once"
                    " to migrate it)"
                )
            self.version = version
            return
        mode = conn.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if str(mode).lower() != "wal":
            raise ConfigError(f"store.state_dir: {self.path}: cannot use WAL journaling (got {mode})")
        # FULL: a committed sample survives a power cut too, not only a crash of the process.
        conn.execute("PRAGMA synchronous = FULL")
        version = schema_version(conn)
        if version > SCHEMA_VERSION:
            raise ConfigError(
                f"store.state_dir: {self.path}: made by a newer snapd (schema {version},"
                f" this one knows up to {SCHEMA_VERSION})"
            )
        self.version = migrate(conn)

    def close(self) -> None:
        self.conn.close()

    def write(self, work: Callable[[sqlite3.Connection], T]) -> T:
        """Run ``work`` in one IMMEDIATE transaction, committed before returning."""
        if self.readonly:
            raise StoreError(f"{self.path}: opened read-only")
        try:
            self.conn.execute("BEGIN IMMEDIATE")
            try:
                result = work(self.conn)
                self.conn.execute("COMMIT")
            except BaseException:
                if self.conn.in_transaction:
                    self.conn.execute("ROLLBACK")
                raise
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: {_explain(err)}") from None
        return result

    def read(self, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
        try:
            rows: list[sqlite3.Row] = self.conn.execute(sql, params).fetchall()
            return rows
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: {_explain(err)}") from None
