"""Server-sent events: each event as `event:` and `data:` JSON; heartbeats; the end of a stream."""

from __future__ import annotations

import asyncio
import json

from aiohttp import web
from aiohttp.test_utils import TestClient

from snapd.config import load_settings
from snapd.http import make_app
from snapd.http.events import EncodedEvents, encode
from snapd.service import Event, LinkStatus, NodeInfo
from tests.http_api.conftest import Client, ClientMaker
from tests.http_api.fake_service import FakeService


async def _next_message(response: web.StreamResponse | object) -> tuple[str, str]:
    """(field, value) pairs of the next SSE block, as 'event', 'data' or ':' (a comment)."""
    lines: list[str] = []
    while True:
        raw = await response.content.readline()  # type: ignore[attr-defined]
        line = raw.decode().rstrip("\n")
        if not line:
            if lines:
                break
            continue
        lines.append(line)
    if lines[0].startswith(":"):
        return ":", lines[0][1:].strip()
    fields = dict(line.split(": ", 1) for line in lines)
    return fields.get("event", ""), fields.get("data", fields.get("retry", ""))


async def _wait_subscribed(service: FakeService) -> None:
    for _ in range(200):
        if service.hub.subscribers:
            return
        await asyncio.sleep(0.01)
    raise AssertionError("the stream never subscribed")


async def test_events_carry_the_api_models(client: Client, service: FakeService) -> None:
    async with client.get("/api/v1/events") as stream:
        assert stream.headers["Content-Type"] == "text/event-stream"
        assert await _next_message(stream) == ("", "2000")  # the retry hint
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
        await _next_message(stream)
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
    await _next_message(stream)
    await _wait_subscribed(service)
    await client.app.shutdown()
    # The server ends the response: the body reaches EOF instead of hanging.
    rest = await asyncio.wait_for(stream.content.read(), timeout=10)
    assert rest == b""
    assert service.hub.subscribers == 0
    stream.close()


async def test_head_does_not_open_a_stream(client: Client, service: FakeService) -> None:
    answer = await client.head("/api/v1/events")
    assert (answer.status, answer.headers["Content-Type"]) == (200, "text/event-stream")
    assert service.hub.subscribers == 0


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
