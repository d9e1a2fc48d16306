"""EventHub: fan-out, bounded queues, unsubscribe on exit."""

from __future__ import annotations

import asyncio
import contextlib

from snapd.service import Event, EventHub, LinkStatus, RoundState


async def test_every_subscriber_gets_every_event_in_order() -> None:
    hub = EventHub()
    async with hub.subscribe() as first, hub.subscribe() as second:
        assert hub.subscribers == 2
        for reason in ("a", "b"):
            hub.publish(Event("link", LinkStatus("up", reason)))
        got = [await anext(first), await anext(first), await anext(second)]
    assert [e.data for e in got] == [LinkStatus("up", "a"), LinkStatus("up", "b"), LinkStatus("up", "a")]
    assert hub.subscribers == 0


async def test_a_slow_subscriber_loses_the_oldest_events() -> None:
    hub = EventHub(queue_size=2)
    async with hub.subscribe() as events:
        for reason in ("1", "2", "3"):
            hub.publish(Event("link", LinkStatus("down", reason)))
        assert hub.dropped == 1
        first = await anext(events)
    assert first.data == LinkStatus("down", "2")


def test_final_states() -> None:
    assert {s for s in RoundState if s.final} == {RoundState.COMPLETE, RoundState.STOPPED, RoundState.FAILED}


async def test_a_cancelled_wait_loses_no_event() -> None:
    hub = EventHub()
    async with hub.subscribe() as events:
        waiting = asyncio.ensure_future(anext(events))
        await asyncio.sleep(0)
        waiting.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await waiting
        hub.publish(Event("link", LinkStatus("up", "after")))
        assert (await anext(events)).data == LinkStatus("up", "after")
