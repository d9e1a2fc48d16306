"""Server-sent events: each event as `event:` and `data:` JSON; heartbeats; the end of a stream."""

from __future__ import annotations

import asyncio
import json

from aiohttp import ClientResponse, web
from aiohttp.test_utils import TestClient

from snapd.config import load_settings
from snapd.daemon.events import EventHub
from snapd.domain import Event, LinkStatus, NodeInfo
from snapd.http import make_app
from snapd.http.events import EncodedEvents, encode
from tests.http_api.conftest import Client, ClientMaker
from tests.http_api.fake_service import FakeService
from tests.timeouts import scaled


async def _line(response: ClientResponse) -> str:
    raw: bytes = await response.content.readline()
    return raw.decode().rstrip("\n")


async def _opening(response: ClientResponse) -> str:
    """A new stream's first two lines, the retry hint and a comment: the comment's text."""
    assert await _line(response) == "retry: 2000"
    comment = await _line(response)
    assert comment.startswith(": boot "), comment
    return comment[2:]


async def _next_block(response: ClientResponse) -> dict[str, str]:
    """The fields of the next event, or a comment line (a heartbeat) as {':': its text}.

    Every blank line must end an event: a blank line after nothing, or after a comment, is what
    makes clients such as httpx-sse hand out an event without data."""
    lines: list[str] = []
    while True:
        line = await _line(response)
        if not line:
            assert lines, "a blank line that ends no event (or the end of the stream)"
            break
        if line.startswith(":") and not lines:
            return {":": line[1:].strip()}
        lines.append(line)
    return dict(line.split(": ", 1) for line in lines)


async def _next_message(response: ClientResponse) -> tuple[str, str]:
    """The next SSE block as (kind, value): ('event name', data) or (':', comment)."""
    fields = await _next_block(response)
    if ":" in fields:
        return ":", fields[":"]
    return fields["event"], fields["data"]


async def _wait_subscribed(service: FakeService) -> None:
    for _ in range(200):
        if service.hub.subscribers:
            return
        await asyncio.sleep(0.01)
    raise AssertionError("the stream never subscribed")


async def test_events_carry_the_api_models(client: Client, service: FakeService) -> None:
    async with client.get("/api/v1/events") as stream:
        assert stream.headers["Content-Type"] == "text/event-stream"
        await _opening(stream)
        await _wait_subscribed(service)
        await client.post("/api/v1/rounds", json={"polls": 4})
        service.hub.publish(Event("link", LinkStatus("down", "read error: EIO")))
        service.hub.publish(Event("node", NodeInfo(id=9, state="unsupported", warning="protocol version 2")))
        service.finish(1, [])
        kinds = []
        for _ in range(5):
            kind, data = await _next_message(stream)
            kinds.append(kind)
            payload = json.loads(data)
            if kind == "link":
                assert payload == {"state": "down", "reason": "read error: EIO"}
            if kind == "node":
                assert payload["warning"] == "protocol version 2"
            if kind == "positions":
                assert payload["stage"] == "final"
        assert kinds == ["round", "link", "node", "positions", "round"]
    for _ in range(200):
        if not service.hub.subscribers:
            break
        await asyncio.sleep(0.01)
    assert service.hub.subscribers == 0  # the client left: unsubscribed


async def test_idle_streams_get_heartbeats(aiohttp_client: ClientMaker, service: FakeService) -> None:
    quick = load_settings(None, env={}, overrides={"http.sse_heartbeat_s": 0.02})
    client: TestClient[web.Request, web.Application] = await aiohttp_client(make_app(service, quick))
    async with client.get("/api/v1/events") as stream:
        await _opening(stream)
        assert await _next_message(stream) == (":", "keepalive")
        service.hub.publish(Event("link", LinkStatus("up", "opened")))
        # The read pending across heartbeats still gets the event.
        while (message := await _next_message(stream))[0] == ":":
            pass
        assert message[0] == "link"


async def test_shutdown_ends_open_streams(aiohttp_client: ClientMaker, service: FakeService) -> None:
    client: TestClient[web.Request, web.Application] = await aiohttp_client(
        make_app(service, load_settings(None, env={}))
    )
    stream = await client.get("/api/v1/events")
    await _opening(stream)
    await _wait_subscribed(service)
    await client.app.shutdown()
    # The server ends the response: the body reaches EOF instead of hanging.
    rest = await asyncio.wait_for(stream.content.read(), scaled(10))
    assert rest == b""
    assert service.hub.subscribers == 0
    stream.close()


async def test_head_does_not_open_a_stream(client: Client, service: FakeService) -> None:
    answer = await client.head("/api/v1/events")
    assert (answer.status, answer.headers["Content-Type"]) == (200, "text/event-stream")
    assert service.hub.subscribers == 0


async def test_every_event_has_an_increasing_id_and_a_new_stream_says_where_it_starts(
    client: Client, service: FakeService
) -> None:
    boot = service.hub.boot
    service.hub.publish(Event("link", LinkStatus("up", "before")))
    async with client.get("/api/v1/events") as stream:
        assert await _opening(stream) == f"boot {boot}, after {boot}-1"
        await _wait_subscribed(service)
        for k in range(3):
            service.hub.publish(Event("node", NodeInfo(id=k + 1)))
        got = [await _next_block(stream) for _ in range(3)]
    assert [(b["event"], b["id"]) for b in got] == [("node", f"{boot}-{k}") for k in (2, 3, 4)]


async def _read_events(client: Client, count: int, **kwargs: object) -> list[dict[str, str]]:
    """The first ``count`` events of a new stream (its opening checked and skipped)."""
    async with client.get("/api/v1/events", **kwargs) as stream:  # type: ignore[arg-type]
        assert ", after" not in await _opening(stream)  # it replays (or resets): no start id
        return [await _next_block(stream) for _ in range(count)]


async def _wait_unsubscribed(service: FakeService) -> None:
    for _ in range(200):
        if not service.hub.subscribers:
            return
        await asyncio.sleep(0.01)
    raise AssertionError("the stream never ended")


async def test_a_client_that_reconnects_gets_what_it_missed(client: Client, service: FakeService) -> None:
    async with client.get("/api/v1/events") as stream:
        await _opening(stream)
        await _wait_subscribed(service)
        await client.post("/api/v1/rounds", json={"polls": 4})
        seen = await _next_block(stream)
    assert seen["event"] == "round"
    await _wait_unsubscribed(service)
    # While it is away: the round finishes (positions, then the round), and the link drops.
    service.finish(1, [])
    service.hub.publish(Event("link", LinkStatus("down", "EOF")))
    missed = await _read_events(client, 3, headers={"Last-Event-ID": seen["id"]})
    assert [b["event"] for b in missed] == ["positions", "round", "link"]
    assert json.loads(missed[1]["data"])["state"] == "complete"
    boot, number = seen["id"].rsplit("-", 1)
    assert [b["id"] for b in missed] == [f"{boot}-{int(number) + k}" for k in (1, 2, 3)]
    # Without headers (?last_event_id=), the same; the header wins over the query.
    by_query = await _read_events(client, 3, params={"last_event_id": seen["id"]})
    assert by_query == missed
    both = await _read_events(
        client, 1, params={"last_event_id": seen["id"]}, headers={"Last-Event-ID": missed[1]["id"]}
    )
    assert both == missed[2:]


async def test_ids_of_a_restarted_daemon_or_past_the_buffer_get_a_reset_event(
    aiohttp_client: ClientMaker,
) -> None:
    service = FakeService()
    service.hub = EventHub(replay=2)
    client: Client = await aiohttp_client(make_app(service, load_settings(None, env={})))
    before_restart = EventHub().publish(Event("link", LinkStatus("up", "old process"))).id
    first = service.hub.publish(Event("link", LinkStatus("up", "1"))).id
    for k in (2, 3, 4):  # the buffer keeps 3 and 4: the two after 2, not the three after 1
        service.hub.publish(Event("link", LinkStatus("up", str(k))))
    for resume_from, reason in (
        (before_restart, "restarted"),
        (first, "too_old"),
        ("nonsense", "unknown_id"),
    ):
        (reset,) = await _read_events(client, 1, headers={"Last-Event-ID": resume_from})
        assert reset["event"] == "reset"
        assert json.loads(reset["data"])["reason"] == reason
        assert reset["id"] == service.hub.last_id  # resume from here after re-fetching
    # From the reset's id, a later reconnect continues without a gap.
    service.hub.publish(Event("node", NodeInfo(id=2)))
    (after,) = await _read_events(client, 1, headers={"Last-Event-ID": reset["id"]})
    assert (after["event"], after["id"]) == ("node", service.hub.last_id)


def test_each_event_is_encoded_once_and_the_cache_stays_small() -> None:
    cache = EncodedEvents(size=2)
    first, second, third = (Event("link", LinkStatus("up", str(k))) for k in range(3))
    encoded = cache.encode(first)
    assert encoded == encode(first)
    assert cache.encode(first) is encoded
    cache.encode(second)
    cache.encode(third)  # evicts the first
    assert cache.encode(first) is not encoded
    assert cache.encode(first) == encoded
