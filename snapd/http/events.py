"""``GET /api/v1/events``: the service's events as server-sent events.

Each event is ``event: <kind>``, ``id: <boot>-<n>`` and ``data: <JSON>`` (the same model as the
matching GET endpoint: a round, the positions, a node, or the link state). A client that
reconnects with ``Last-Event-ID`` (an EventSource does it by itself), or with
``?last_event_id=`` when it cannot set headers (the header wins), gets the events it missed, or
one ``reset`` event (``ResetOut``) when they cannot be replayed: it re-fetches the state, and
resumes from the reset's id. A new stream starts with the ``retry:`` hint and the id to resume
from. An idle stream gets a comment line every ``http.sse_heartbeat_s`` so that proxies keep it
open; the stream ends when the client goes away, falls too far behind (it then resumes by
reconnecting), or the server shuts down.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from aiohttp import web
from pydantic import BaseModel

from snapd.domain import Event, LinkStatus, NodeInfo, Positions, Round, StreamReset
from snapd.http import schemas as s
from snapd.http.keys import CLOSING_KEY, SERVICE_KEY, SETTINGS_KEY, STATS_KEY

RETRY_MS = 2000  # how long a browser's EventSource waits before it reconnects
LAST_EVENT_ID_MAX = 100  # characters of a Last-Event-ID read (ours are 36 at most)


def event_model(event: Event) -> BaseModel:
    data = event.data
    if isinstance(data, Round):
        return s.RoundOut.from_domain(data)
    if isinstance(data, Positions):
        return s.PositionsOut.from_domain(data)
    if isinstance(data, NodeInfo):
        return s.NodeOut.from_domain(data)
    if isinstance(data, LinkStatus):
        return s.LinkOut.from_domain(data)
    if isinstance(data, StreamReset):
        return s.ResetOut.from_domain(data)
    raise TypeError(f"no event model for {type(data).__name__}")


def encode(event: Event) -> bytes:
    """One SSE message (the JSON has no newlines: one ``data:`` line; ids have none either)."""
    id_line = f"id: {event.id}\n" if event.id else ""
    return f"event: {event.kind}\n{id_line}data: {event_model(event).model_dump_json()}\n\n".encode()


class EncodedEvents:
    """Every stream sends the same event objects in the same order: encode each once.

    A small identity cache (events are frozen; the cache holds them, so an id is never reused
    while cached). A stream lagging more than ``size`` events behind just encodes again.
    """

    def __init__(self, size: int = 64) -> None:
        self._size = size
        self._cache: dict[int, tuple[Event, bytes]] = {}

    def encode(self, event: Event) -> bytes:
        hit = self._cache.get(id(event))
        if hit is not None and hit[0] is event:
            return hit[1]
        data = encode(event)
        if len(self._cache) >= self._size:
            del self._cache[next(iter(self._cache))]  # the oldest (dicts keep insertion order)
        self._cache[id(event)] = (event, data)
        return data


ENCODED_KEY = web.AppKey("encoded_events", EncodedEvents)


def last_event_id(request: web.Request) -> str | None:
    """The id the client resumes from: the ``Last-Event-ID`` header, else ``?last_event_id=``.

    The header wins: an EventSource opened with the query keeps that URL when it reconnects by
    itself, but sends the id of the last event it got in the header."""
    found = request.headers.get("Last-Event-ID") or request.query.get("last_event_id") or ""
    return found[:LAST_EVENT_ID_MAX] or None


async def events(request: web.Request) -> web.StreamResponse:
    service = request.app[SERVICE_KEY]
    heartbeat_s = request.app[SETTINGS_KEY].http.sse_heartbeat_s
    closing = request.app[CLOSING_KEY]
    stats = request.app[STATS_KEY]
    response = web.StreamResponse(
        headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    )
    await response.prepare(request)
    if request.method == "HEAD":
        return response  # the headers say what the stream is; there is no body to wait for
    stats.event_streams += 1
    closed: asyncio.Future[Any] = asyncio.ensure_future(closing.wait())
    pending: asyncio.Future[Any] | None = None
    try:
        async with service.subscribe_events(last_event_id(request)) as stream:
            # A stream that replays nothing says where it starts, so that a client that loses it
            # before any event still resumes from here; one that replays must not (a client cut
            # off during the replay resumes from the last replayed event it got).
            start = "" if stream.replayed else f"id: {stream.start_id}\n"
            await response.write(f"retry: {RETRY_MS}\n{start}\n".encode())
            while not closing.is_set():
                if pending is None:
                    pending = asyncio.ensure_future(anext(stream))
                # Waiting on the same pending read across heartbeats: no read is cancelled
                # (and no event lost) until the stream ends.
                done, _ = await asyncio.wait(
                    {pending, closed}, timeout=heartbeat_s, return_when="FIRST_COMPLETED"
                )
                if pending in done:
                    event: Event = pending.result()
                    pending = None
                    await response.write(request.app[ENCODED_KEY].encode(event))
                elif not done:
                    await response.write(b": keepalive\n\n")
    except (ConnectionResetError, StopAsyncIteration):
        pass  # the client left, or the service ended the stream
    finally:
        stats.event_streams -= 1
        for task in (pending, closed):
            if task is not None and not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
                    await task
    return response
