"""``AsyncStore``: a ``Store`` driven from asyncio on one dedicated worker thread.

SQLite calls block (a commit with ``synchronous=FULL`` waits for fsync), so the event loop never
makes them itself: every call is handed to a single-thread executor, which also serializes them,
so the one connection is never used by two threads at once.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from pathlib import Path
from typing import Concatenate, ParamSpec, TypeVar

from snapd.store.database import Store

P = ParamSpec("P")
T = TypeVar("T")


class AsyncStore:
    """``await db.call(Store.add_samples, round_id, active, samples)``; ``await db.close()``."""

    def __init__(self, store: Store, executor: ThreadPoolExecutor) -> None:
        self.store = store
        self._executor = executor

    @classmethod
    async def open(
        cls, state_dir: str | Path, *, readonly: bool = False, busy_timeout_s: float = 5.0
    ) -> AsyncStore:
        executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="snapd-store")
        loop = asyncio.get_running_loop()
        try:
            store = await loop.run_in_executor(
                executor, partial(Store.open, state_dir, readonly=readonly, busy_timeout_s=busy_timeout_s)
            )
        except BaseException:
            executor.shutdown(wait=False)
            raise
        return cls(store, executor)

    async def call(self, method: Callable[Concatenate[Store, P], T], *args: P.args, **kwargs: P.kwargs) -> T:
        """Run ``method(store, *args, **kwargs)`` on the store's thread."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, partial(method, self.store, *args, **kwargs))

    async def close(self) -> None:
        """Close the database on its thread, then stop the thread (queued calls finish first)."""
        await self.call(Store.close)
        self._executor.shutdown(wait=True)
