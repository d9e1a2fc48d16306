"""Migrations: a database of an older version is brought forward in steps, data kept."""

from __future__ import annotations

from pathlib import Path

import pytest

from snapd.domain import Sample
from snapd.errors import ConfigError
from snapd.store import Store, schema


def test_an_old_database_is_migrated_forward_and_keeps_its_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with Store.open(tmp_path) as store:
        r = store.create_round(polls=3, give_up=0)
        store.add_samples(r.id, 1, [Sample(tx=2, rx=1, rssi=-50.0, seq=0, t=1.0)])
    # A later snapd with a second migration.
    extended = (*schema.MIGRATIONS, ("ALTER TABLE samples ADD COLUMN note TEXT NOT NULL DEFAULT '-'",))
    monkeypatch.setattr(schema, "MIGRATIONS", extended)
    monkeypatch.setattr(schema, "SCHEMA_VERSION", len(extended))
    with Store.open(tmp_path) as store:
        conn = store._db.conn
        assert schema.schema_version(conn) == len(extended)
        assert [tuple(row) for row in conn.execute("SELECT rssi, note FROM samples")] == [(-50.0, "-")]
        assert store.count_samples(r.id) == 1


def test_a_failing_migration_leaves_the_old_version(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    Store.open(tmp_path).close()
    broken = (*schema.MIGRATIONS, ("CREATE TABLE extra (x INTEGER)", "THIS IS NOT SQL"))
    monkeypatch.setattr(schema, "MIGRATIONS", broken)
    monkeypatch.setattr(schema, "SCHEMA_VERSION", len(broken))
    with pytest.raises(ConfigError, match=r"store\.state_dir: .*syntax error"):
        Store.open(tmp_path)
    monkeypatch.undo()
    with Store.open(tmp_path) as store:
        conn = store._db.conn
        assert schema.schema_version(conn) == schema.SCHEMA_VERSION
        tables = {row[0] for row in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        assert "extra" not in tables  # the half-done migration was rolled back as a whole
