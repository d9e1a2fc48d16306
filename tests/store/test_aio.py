"""AsyncStore: calls run on one worker thread, never on the event loop's."""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

from snapd.domain import Sample
from snapd.store import AsyncStore, Store


def _thread_name(store: Store) -> str:
    del store
    return threading.current_thread().name


async def test_calls_run_on_the_store_thread_and_in_order(tmp_path: Path) -> None:
    db = await AsyncStore.open(tmp_path)
    try:
        assert (await db.call(_thread_name)).startswith("snapd-store")
        r = await db.call(Store.create_round, polls=20, give_up=5)
        reports = [[Sample(tx=2, rx=1, rssi=-50.0, seq=seq, t=1.0)] for seq in range(20)]
        # Concurrent callers: each report commits in its own transaction, none is lost.
        results = await asyncio.gather(*(db.call(Store.add_samples, r.id, 1, rep) for rep in reports))
        assert [len(x) for x in results] == [1] * 20
        assert await db.call(Store.count_samples, r.id) == 20
    finally:
        await db.close()
    with Store.open(tmp_path, readonly=True) as again:
        assert again.count_samples(1) == 20
