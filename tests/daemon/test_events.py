"""EventHub: fan-out in order, numbered events, resuming from an id, resets, lagging streams."""

from __future__ import annotations

import asyncio
import contextlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snapd.daemon.events import EventHub, parse_event_id
from snapd.domain import Event, LinkStatus, StreamReset


def _link(reason: str) -> Event:
    return Event("link", LinkStatus("up", reason))


async def _take(stream: object, count: int) -> list[Event]:
    return [await anext(stream) for _ in range(count)]  # type: ignore[call-overload]


async def test_every_subscriber_gets_every_event_in_order_with_increasing_ids() -> None:
    hub = EventHub(boot="b007")
    assert hub.last_id == "b007-0"
    async with hub.subscribe() as first, hub.subscribe() as second:
        assert hub.subscribers == 2
        assert (first.start_id, first.replayed) == ("b007-0", 0)
        for reason in ("a", "b"):
            hub.publish(_link(reason))
        got = [*await _take(first, 2), await anext(second)]
    assert [e.data for e in got] == [LinkStatus("up", "a"), LinkStatus("up", "b"), LinkStatus("up", "a")]
    assert [e.id for e in got] == ["b007-1", "b007-2", "b007-1"]
    assert hub.subscribers == 0


async def test_a_stream_resumes_after_the_id_it_names_then_goes_on_live() -> None:
    hub = EventHub(boot="ab")
    ids = [hub.publish(_link(str(k))).id for k in range(5)]
    async with hub.subscribe(ids[1]) as stream:
        assert (stream.replayed, stream.start_id) == (3, ids[-1])
        hub.publish(_link("live"))
        got = await _take(stream, 4)
    assert [e.id for e in got] == [*ids[2:], "ab-6"]
    assert got[-1].data == LinkStatus("up", "live")
    assert hub.resumed == 1
    async with hub.subscribe(hub.last_id) as current:  # nothing missed: nothing replayed
        assert current.replayed == 0


async def _reset_of(hub: EventHub, last_event_id: str) -> StreamReset:
    async with hub.subscribe(last_event_id) as stream:
        assert stream.replayed == 1
        event = await anext(stream)
    assert event.kind == "reset"
    # The reset carries the newest id, so that the client resumes from there after re-fetching.
    assert event.id == hub.last_id
    assert isinstance(event.data, StreamReset)
    return event.data


async def test_an_id_older_than_the_buffer_gets_a_reset_not_a_gap() -> None:
    hub = EventHub(boot="ab", replay=3)
    for k in range(10):
        hub.publish(_link(str(k)))
    assert (await _reset_of(hub, "ab-6")).reason == "too_old"
    async with hub.subscribe("ab-7") as stream:  # the three after it are all kept
        assert [e.id for e in await _take(stream, 3)] == ["ab-8", "ab-9", "ab-10"]
    assert hub.resets == 1


async def test_ids_of_another_process_or_never_issued_get_a_reset() -> None:
    old, new = EventHub(), EventHub()
    assert old.boot != new.boot  # 64 random bits each
    stale = old.publish(_link("before the restart")).id
    new.publish(_link("after"))
    assert (await _reset_of(new, stale)).reason == "restarted"
    for never in ("garbage", f"{new.boot}-99", "-1", "ab-"):
        assert (await _reset_of(new, never)).reason == "unknown_id", never


async def test_without_replay_only_a_current_id_resumes() -> None:
    hub = EventHub(boot="ab", replay=0)
    hub.publish(_link("1"))
    async with hub.subscribe("ab-1") as stream:
        assert stream.replayed == 0
    hub.publish(_link("2"))
    assert (await _reset_of(hub, "ab-1")).reason == "too_old"


@settings(max_examples=60, deadline=None)
@given(replay=st.integers(0, 5), published=st.integers(0, 12), data=st.data())
def test_a_resumed_stream_is_exactly_the_missed_events_or_a_reset(
    replay: int, published: int, data: st.DataObject
) -> None:
    seen = data.draw(st.integers(0, published), label="last id the client saw")

    async def check() -> None:
        hub = EventHub(boot="cafe", replay=replay)
        for k in range(published):
            hub.publish(_link(str(k)))
        async with hub.subscribe(f"cafe-{seen}") as stream:
            got = await _take(stream, stream.replayed)
        if published - seen <= replay:
            assert [e.id for e in got] == [f"cafe-{k}" for k in range(seen + 1, published + 1)]
        else:
            assert [e.kind for e in got] == ["reset"]

    asyncio.run(check())


async def test_a_lagging_stream_ends_after_what_it_has_instead_of_losing_events() -> None:
    hub = EventHub(queue_size=2, boot="ab")
    async with hub.subscribe() as events:
        for reason in ("1", "2", "3", "4"):
            hub.publish(_link(reason))
        assert (hub.lagged, hub.dropped, hub.subscribers) == (1, 1, 0)
        assert [e.id for e in await _take(events, 2)] == ["ab-1", "ab-2"]
        with pytest.raises(StopAsyncIteration):
            await anext(events)
    # Its client reconnects with the last id it got and misses nothing.
    async with hub.subscribe("ab-2") as resumed:
        assert [e.id for e in await _take(resumed, 2)] == ["ab-3", "ab-4"]


async def test_a_cancelled_wait_loses_no_event() -> None:
    hub = EventHub()
    async with hub.subscribe() as events:
        waiting = asyncio.ensure_future(anext(events))
        await asyncio.sleep(0)
        waiting.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await waiting
        hub.publish(_link("after"))
        assert (await anext(events)).data == LinkStatus("up", "after")


def test_ids_parse_and_bad_settings_are_refused() -> None:
    assert parse_event_id("0f-12") == ("0f", 12)
    assert parse_event_id(" 0f-12 ") == ("0f", 12)
    assert parse_event_id("0F-12") is None
    assert parse_event_id("0f-12-3") is None
    with pytest.raises(ValueError, match="replay"):
        EventHub(replay=-1)
    with pytest.raises(ValueError, match="hex"):
        EventHub(boot="not hex")
