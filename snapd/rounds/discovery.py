"""The daemon's discovery task: find the sensors once the link is up, and again after it was lost.

Discovery shares a lock with the rounds, so that it never runs during one (a round that asks
for rounds while discovery runs stays ``pending``). When fewer than three usable sensors
answer, or ids are missing below the highest one (a lost ANNOUNCE; at most ``GAP_RETRIES``
times), it tries again after a backoff doubling from ``retry_min_s`` to ``retry_max_s``.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Awaitable, Callable, Sequence
from datetime import UTC, datetime

from snapd.config import DiscoverySettings
from snapd.domain import NodeInfo, NodeState
from snapd.rounds.engine import KnownNode, Rotation
from snapd.wire import AnswerTimeout, LinkError, LinkEvent, LinkState, SerialLink

log = logging.getLogger(__name__)

MIN_SENSORS = 3
GAP_RETRIES = 3
"""Extra discoveries for sensors missing from the ids 1..highest, before rounds go on without them."""


def node_info(known: KnownNode, *, state: NodeState = "idle") -> NodeInfo:
    """A discovered sensor as the API shows it."""
    ann = known.announce
    warning = None
    if not known.eligible:
        state = "unsupported"
        warning = f"protocol version {ann.fw_version} is not supported: left out of rounds"
    return NodeInfo(
        id=known.id,
        last_seen=datetime.fromtimestamp(known.last_seen, UTC),
        battery_mv=ann.battery_mv,
        rssi_kind="adc" if known.rssi_kind == "adc" else "dbm",
        tx_power=ann.tx_power,
        state=state,
        fw_version=ann.fw_version,
        relay=ann.is_relay,
        warning=warning,
    )


class DiscoveryTask:
    """Owns one task; ``start()`` it, ``stop()`` cancels and awaits it."""

    def __init__(
        self,
        rotation: Rotation,
        link: SerialLink,
        settings: DiscoverySettings,
        *,
        lock: asyncio.Lock,
        on_nodes: Callable[[Sequence[NodeInfo]], Awaitable[None]],
    ) -> None:
        self._rotation = rotation
        self._link = link
        self.settings = settings
        self._lock = lock
        self._on_nodes = on_nodes
        self._relinked = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self._unhook: Callable[[], None] | None = None
        self.rounds = 0

    @property
    def alive(self) -> bool:
        """Not dead of a bug (a task that ended cleanly, or was never started, counts as alive)."""
        task = self._task
        return task is None or not task.done() or task.cancelled() or task.exception() is None

    def start(self) -> None:
        self._unhook = self._link.on_state(self._on_link)
        self._task = asyncio.get_running_loop().create_task(self._run(), name="discovery")

    async def stop(self) -> None:
        if self._unhook is not None:
            self._unhook()
            self._unhook = None
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            try:
                await task
            except asyncio.CancelledError:
                pass
            except Exception:  # dead of a bug before the stop: said once, never a crash on exit
                log.exception("the discovery task had died")

    def _on_link(self, event: LinkEvent) -> None:
        if event.state is LinkState.UP:
            self._relinked.set()

    async def _run(self) -> None:
        delay = self.settings.retry_min_s
        gap_tries = 0
        while True:
            await self._link.wait_up()
            self._relinked.clear()
            found = await self._discover_once()
            missing = missing_ids(found)
            if len(found) >= MIN_SENSORS and (not missing or gap_tries >= GAP_RETRIES):
                delay, gap_tries = self.settings.retry_min_s, 0
                await self._relinked.wait()  # the relay was away: the node set may have changed
                continue
            if len(found) >= MIN_SENSORS:
                # Ids run from 1 without gaps (the paper's rule): a gap is a sensor whose
                # ANNOUNCE was lost, worth a few more looks before rounds go on without it.
                gap_tries += 1
                log.info("sensor(s) %s did not answer: discovering again in %.1f s", missing, delay)
            else:
                log.info("%d usable sensors found: discovering again in %.1f s", len(found), delay)
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(delay):
                    await self._relinked.wait()
            delay = min(delay * 2, self.settings.retry_max_s)

    async def _discover_once(self) -> set[int]:
        """The eligible sensors known after one discovery (those found before included)."""
        async with self._lock:
            try:
                nodes = await self._rotation.discover()
            except (LinkError, AnswerTimeout) as err:
                log.warning("discovery failed: %s", err)
                return set()
        self.rounds += 1
        await self._on_nodes([node_info(k) for k in nodes.values()])
        return {k.id for k in nodes.values() if k.eligible}


def missing_ids(found: set[int]) -> list[int]:
    """The ids below the highest one found that did not answer (sensor ids run 1, 2, 3, ...)."""
    return [i for i in range(1, max(found, default=0)) if i not in found]
