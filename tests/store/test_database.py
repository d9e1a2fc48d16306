"""The SQLite store on a real file: rounds, deduplicated samples, paging, replay, restarts, errors."""

from __future__ import annotations

import io
import sqlite3
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from snapd.domain import Anchor, NodeInfo, NodePosition, Positions, RoundProgress, RoundState, Sample, dedupe
from snapd.errors import ConfigError
from snapd.estimator import Calibration, NodeCalibration
from snapd.formats import read_measurements_csv
from snapd.store import DB_NAME, Store, StoreError, wire_id
from snapd.store.schema import SCHEMA_VERSION


def _exchange(active: int, peer: int, seq: int, rssi: float = -60.0) -> list[Sample]:
    """The two samples of one exchange: peer -> active and active -> peer."""
    return [
        Sample(tx=peer, rx=active, rssi=rssi, seq=seq, t=1000.0 + seq),
        Sample(tx=active, rx=peer, rssi=rssi - 1, seq=seq, t=1000.0 + seq),
    ]


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    opened = Store.open(tmp_path / "state")
    yield opened
    opened.close()


def test_a_new_store_is_migrated_and_in_wal_mode(tmp_path: Path) -> None:
    with Store.open(tmp_path) as store:
        assert store.path == tmp_path / DB_NAME
    conn = sqlite3.connect(tmp_path / DB_NAME)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    conn.close()


def test_round_numbers_persist_across_opens(tmp_path: Path) -> None:
    with Store.open(tmp_path) as store:
        first = store.create_round(polls=20, give_up=5)
        second = store.create_round(polls=20, give_up=5)
    with Store.open(tmp_path) as store:
        third = store.create_round(polls=10, give_up=0, tx_power=7, continuous=True)
        assert store.round_counter() == 3
    assert [first.id, second.id, third.id] == [1, 2, 3]
    assert (third.state, third.polls, third.tx_power, third.continuous) == (RoundState.PENDING, 10, 7, True)


def test_wire_ids_wrap_without_zero() -> None:
    assert [wire_id(n) for n in (1, 65535, 65536, 65537, 131071)] == [1, 65535, 1, 2, 1]


def test_round_lifecycle_stamps_times(store: Store) -> None:
    created = store.create_round(polls=20, give_up=5)
    running = store.update_round(created.id, state=RoundState.RUNNING)
    assert running.started_at is not None
    assert running.ended_at is None
    progress = RoundProgress(nodes_total=5, nodes_done=2, active=3, samples=40, failed_nodes=(4,))
    store.update_round(created.id, progress=progress)
    done = store.update_round(created.id, state=RoundState.STOPPED, reason="stopped on request")
    assert done.ended_at is not None
    assert (done.state, done.reason, done.progress) == (RoundState.STOPPED, "stopped on request", progress)
    with pytest.raises(StoreError, match="no round 99"):
        store.update_round(99, state=RoundState.RUNNING)


def test_rounds_left_running_are_failed_at_the_next_open(tmp_path: Path) -> None:
    with Store.open(tmp_path) as store:
        running = store.create_round(polls=20, give_up=5)
        store.update_round(running.id, state=RoundState.RUNNING)
        pending = store.create_round(polls=20, give_up=5)
        done = store.create_round(polls=20, give_up=5)
        store.update_round(done.id, state=RoundState.COMPLETE)
    with Store.open(tmp_path) as store:
        assert store.interrupted == [running.id, pending.id]
        states = {r.id: (r.state, r.reason) for r in store.list_rounds()}
    assert states == {
        running.id: (RoundState.FAILED, "restarted"),
        pending.id: (RoundState.FAILED, "restarted"),
        done.id: (RoundState.COMPLETE, None),
    }


def test_duplicates_never_count_twice(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    report = _exchange(1, 2, 0) + _exchange(1, 3, 0)
    fresh = store.add_samples(r.id, 1, report)
    assert [(s.round, s.active) for s in fresh] == [(r.id, 1)] * 4
    assert dedupe(fresh + fresh) == (fresh, 4)  # the store's key is the one rule
    assert store.add_samples(r.id, 1, report) == []
    # A report overlapping the last one: only the new exchange is stored.
    again = store.add_samples(r.id, 1, _exchange(1, 3, 0) + _exchange(1, 3, 1))
    assert [(s.tx, s.rx, s.seq) for s in again] == [(3, 1, 1), (1, 3, 1)]
    # The same (tx, rx, seq) from the other sensor's sweep is another exchange.
    assert len(store.add_samples(r.id, 2, _exchange(2, 1, 0))) == 2
    assert store.count_samples(r.id) == 8


def test_samples_need_a_seq(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    with pytest.raises(ValueError, match="no seq"):
        store.add_samples(r.id, 1, [Sample(tx=2, rx=1, rssi=-50.0)])
    assert store.count_samples(r.id) == 0


def test_a_missing_time_is_filled_in(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    (stored,) = store.add_samples(r.id, 1, [Sample(tx=2, rx=1, rssi=-50.0, seq=0)])
    assert stored.t is not None
    assert stored.t > 1.7e9


def test_paging_visits_every_sample_once_in_order(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    other = store.create_round(polls=20, give_up=5)
    for seq in range(7):
        store.add_samples(r.id, 1, _exchange(1, 2, seq, rssi=-40.0 - seq))
    store.add_samples(other.id, 1, _exchange(1, 2, 0))
    seen: list[Sample] = []
    cursor: int | None = None
    pages = 0
    while True:
        page, cursor = store.samples_page(r.id, cursor, 4)
        seen += page
        pages += 1
        if cursor is None:
            break
    assert pages == 4
    assert len(seen) == 14
    assert seen == list(store.iter_samples(r.id, batch=3))
    assert [s.seq for s in seen[::2]] == list(range(7))
    # A page that ends exactly at the last sample says there is no next one.
    page, cursor = store.samples_page(r.id, None, 14)
    assert (len(page), cursor) == (14, None)


def test_rounds_page_newest_first_to_the_oldest(store: Store) -> None:
    made = [store.create_round(polls=20, give_up=5).id for _ in range(5)]
    seen: list[int] = []
    cursor: int | None = None
    while True:
        page, cursor = store.rounds_page(cursor, 2)
        seen += [r.id for r in page]
        if cursor is None:
            break
    assert seen == made[::-1]
    assert store.count_rounds() == 5
    assert store.rounds_page(None, 5) == (store.list_rounds(), None)
    assert store.rounds_page(made[0], 10) == ([], None)


def test_export_csv_round_trips(store: Store, tmp_path: Path) -> None:
    r = store.create_round(polls=20, give_up=5)
    report = [
        Sample(tx=2, rx=1, rssi=612.0, kind="adc", seq=3, t=1765500000.25, battery_mv=2950, tx_power=255)
    ]
    store.add_samples(r.id, 1, report + _exchange(1, 3, 3))
    out = tmp_path / "round.csv"
    assert store.export_csv(r.id, out) == 3
    assert read_measurements_csv(out) == list(store.iter_samples(r.id))
    with pytest.raises(StoreError, match="no round 42"):
        store.export_csv(42, io.StringIO())


def test_calibration_and_anchors(store: Store) -> None:
    assert store.get_calibration() is None
    assert store.get_anchors() is None
    cal = Calibration(a=-20.0, c=-40.0, nodes={5: NodeCalibration(c=-41.0, tx_offset_db=6.0)})
    store.set_calibration(cal)
    store.set_anchors([Anchor(1, 0.0, 0.0), Anchor(11, 10.5, -2.0)])
    assert store.get_calibration() == cal
    assert store.get_anchors() == [Anchor(1, 0.0, 0.0), Anchor(11, 10.5, -2.0)]
    store.set_anchors([])
    assert store.get_anchors() == []
    r = store.create_round(polls=20, give_up=5, calibration=cal)
    assert store.round_calibration(r.id) == cal


def test_nodes_upsert(store: Store) -> None:
    seen = datetime(2026, 12, 12, 8, 0, tzinfo=UTC)
    store.upsert_node(NodeInfo(id=2, last_seen=seen, battery_mv=2900, rssi_kind="adc", state="idle"))
    store.upsert_node(NodeInfo(id=1, relay=True, state="idle"))
    store.upsert_node(NodeInfo(id=2, last_seen=seen, battery_mv=2800, rssi_kind="adc", state="failed"))
    nodes = store.nodes()
    assert [(n.id, n.battery_mv, n.state, n.relay) for n in nodes] == [
        (1, None, "idle", True),
        (2, 2800, "failed", False),
    ]
    assert nodes[1].last_seen == seen


def test_positions_per_round_and_stage(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    when = datetime(2026, 12, 12, 8, 30, tzinfo=UTC)
    nodes = (
        NodePosition(1, 0.0, 0.0),
        NodePosition(
            2, 3.5, 0.0, cov=((0.2, 0.01), (0.01, 0.1)), localizable=False, flags=("flip_ambiguous",)
        ),
    )
    streaming = Positions(nodes=nodes, stage="streaming", updated_at=when)
    store.save_positions(r.id, streaming)
    assert store.get_positions(r.id) is None
    final = Positions(nodes=nodes, stage="final", updated_at=when.replace(minute=31))
    store.save_positions(r.id, final)
    assert store.get_positions(r.id) == Positions(
        nodes=nodes, stage="final", round=r.id, updated_at=final.updated_at
    )
    assert store.get_positions(r.id, "streaming") == Positions(
        nodes=nodes, stage="streaming", round=r.id, updated_at=when
    )
    assert store.latest_positions() == store.get_positions(r.id)
    with pytest.raises(ValueError, match="finite"):
        store.save_positions(r.id, Positions(nodes=(NodePosition(3, float("nan"), 0.0),), stage="final"))


def test_a_state_dir_that_cannot_be_created_names_it(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("", encoding="utf-8")
    with pytest.raises(ConfigError, match=r"store\.state_dir: .*file/state: cannot create it") as info:
        Store.open(blocker / "state")
    assert info.value.exit_code == 78


def test_a_file_that_is_not_a_database(tmp_path: Path) -> None:
    (tmp_path / DB_NAME).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(ConfigError, match=r"not a snapd database or corrupt"):
        Store.open(tmp_path)


def test_a_newer_schema_is_refused(tmp_path: Path) -> None:
    Store.open(tmp_path).close()
    conn = sqlite3.connect(tmp_path / DB_NAME)
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(ConfigError, match="made by a newer snapd"):
        Store.open(tmp_path)


def test_a_full_disk_is_a_store_error_naming_the_file(store: Store) -> None:
    r = store.create_round(polls=20, give_up=5)
    # Cap the database at its current size: the next page it needs fails as on a full disk.
    pages = store._db.conn.execute("PRAGMA page_count").fetchone()[0]
    store._db.conn.execute(f"PRAGMA max_page_count = {pages}")
    big = [Sample(tx=2, rx=1, rssi=-50.0, seq=seq, t=1.0) for seq in range(5000)]
    with pytest.raises(StoreError, match=rf"{DB_NAME}: no space left"):
        store.add_samples(r.id, 1, big)
    assert store.count_samples(r.id) == 0  # the transaction was rolled back as a whole


def test_readonly_open_reads_and_does_not_touch_running_rounds(tmp_path: Path) -> None:
    with Store.open(tmp_path) as store:
        r = store.create_round(polls=20, give_up=5)
        store.update_round(r.id, state=RoundState.RUNNING)
        store.add_samples(r.id, 1, _exchange(1, 2, 0))
        with Store.open(tmp_path, readonly=True) as reader:
            assert reader.count_samples(r.id) == 2
            assert reader.get_round(r.id).state is RoundState.RUNNING  # type: ignore[union-attr]
            with pytest.raises(StoreError, match="read-only"):
                reader.create_round(polls=1, give_up=0)
    with pytest.raises(ConfigError, match="no snapd database"):
        Store.open(tmp_path / "empty", readonly=True)
