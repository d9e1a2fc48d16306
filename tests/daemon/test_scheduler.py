"""The round scheduler with a real store, tracker and rotation, against a fake relay on a real pty."""

from __future__ import annotations

import asyncio
import random
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from snapd.config import EstimatorSettings, RoundSettings
from snapd.daemon.events import EventHub
from snapd.daemon.scheduler import RoundScheduler
from snapd.daemon.worker import Tracker
from snapd.domain import Conflict, InvalidRequest, RoundRequest, RoundState
from snapd.estimator import Calibration
from snapd.rounds.engine import Rotation
from snapd.store.aio import AsyncStore
from snapd.store.database import Store
from snapd.wire import messages as m
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.harness import wait_until
from tests.fakes.pty import PtyRelay
from tests.fakes.rotation import fast_rotation
from tests.timeouts import scaled

FAST = fast_rotation(max_retries=1)


@dataclass
class Rig:
    pty: PtyRelay
    link: SerialLink
    store: AsyncStore
    scheduler: RoundScheduler
    lock: asyncio.Lock
    hub: EventHub


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    pty = PtyRelay(tmp_path / "relay", node_ids=(1, 2, 3, 4))
    pty.plug()
    try:
        link = SerialLink(
            str(pty.path), ack_timeout_s=0.1, max_retries=2, reconnect_min_s=0.05, rng=random.Random(1)
        )
        relay = RelayClient(link, answer_timeout_s=0.2, broadcast_window_s=0.1, rng=random.Random(2))
        store = await AsyncStore.open(tmp_path)
        tracker = Tracker(Calibration(), {}, EstimatorSettings(streaming=False))
        hub = EventHub()
        lock = asyncio.Lock()
        rotation = Rotation(relay, link, FAST)
        scheduler = RoundScheduler(
            store, rotation, tracker, link, hub, RoundSettings(polls=3, give_up=0), discovery_lock=lock
        )
        await relay.start()
        await link.start()
        try:
            await link.wait_up(5.0)
            yield Rig(pty, link, store, scheduler, lock, hub)
        finally:
            await scheduler.close()
            await relay.stop()
            await link.stop()
            await tracker.close()
            await store.close()
    finally:
        pty.unplug()


async def _ended(rig: Rig, round_id: int) -> RoundState:
    async with asyncio.timeout(scaled(20)):
        while True:
            r = await rig.scheduler.get_round(round_id)
            if r.state.final:
                return r.state
            await asyncio.sleep(0.02)


async def test_a_round_is_stored_solved_and_complete(rig: Rig) -> None:
    started = await rig.scheduler.start_round(RoundRequest())
    assert started.state is RoundState.PENDING
    assert started.polls == 3  # the configured default
    assert await _ended(rig, started.id) is RoundState.COMPLETE
    stored = await rig.store.call(Store.get_round, started.id)
    assert stored is not None
    assert stored.state is RoundState.COMPLETE
    assert stored.progress.samples == await rig.store.call(Store.count_samples, started.id) == 4 * 3 * 3 * 2
    assert (await rig.store.call(Store.get_positions, started.id, "final")) is not None
    assert rig.scheduler.positions.stage == "final"


async def test_one_round_at_a_time_and_bad_values_refused(rig: Rig) -> None:
    with pytest.raises(InvalidRequest, match="polls"):
        await rig.scheduler.start_round(RoundRequest(polls=0))
    with pytest.raises(InvalidRequest, match="give_up"):
        await rig.scheduler.start_round(RoundRequest(give_up=300))
    first = await rig.scheduler.start_round(RoundRequest(polls=50))
    with pytest.raises(Conflict, match=f"round {first.id}"):
        await rig.scheduler.start_round(RoundRequest())
    await rig.scheduler.stop_round(first.id)


async def test_a_round_stopped_while_pending_never_runs(rig: Rig) -> None:
    async with rig.lock:  # a discovery is under way: the round waits
        started = await rig.scheduler.start_round(RoundRequest())
        await asyncio.sleep(0.05)
        assert (await rig.scheduler.get_round(started.id)).state is RoundState.PENDING
        stopping = asyncio.create_task(rig.scheduler.stop_round(started.id))
        await wait_until(lambda: rig.scheduler._run is not None and rig.scheduler._run.stop_requested)
    stopped = await stopping
    assert stopped.state is RoundState.STOPPED
    assert not any(isinstance(msg, m.SetActive) for _, msg in rig.pty.relay.acted)
    # and the stop is not left over for the next round
    again = await rig.scheduler.start_round(RoundRequest())
    assert await _ended(rig, again.id) is RoundState.COMPLETE


async def test_no_round_while_the_link_is_down(rig: Rig) -> None:
    await rig.link.stop()
    with pytest.raises(Conflict, match="link"):
        await rig.scheduler.start_round(RoundRequest())
