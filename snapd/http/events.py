"""``GET /api/v1/events``: the service's events as server-sent events.

Each event is ``event: <kind>``, ``id: <boot>-<n>`` and ``data: <JSON>`` (the same model as the
matching GET endpoint: a round, the positions, a node, or the link state). A client that
reconnects with ``Last-Event-ID`` (an EventSource does it by itself), or with
``?last_event_id=`` when it cannot set headers (the header wins), gets the events it missed, or
one ``reset`` event (``ResetOut``) when they cannot be replayed: it re-fetches the state, and
resumes from the reset's id. A new stream starts with the ``retry:`` hint and a comment line
naming the daemon process's boot id and, when it replays nothing, the id it starts after
(``: boot <boot>, after <boot>-<n>``). An idle stream gets a comment line every
``http.sse_heartbeat_s`` so that proxies keep it open; the stream ends when the client goes
away, falls too far behind (it then resumes by reconnecting), or the server shuts down.

Only events end with a blank line. A blank line after the opening or a heartbeat would make some
clients hand out an event without data: httpx-sse does, for every blank line once it has seen
an ``id:`` (it keeps the last id, as the standard says, and dispatches whenever one is set).
The opening's ``retry:`` field takes effect as it is read, and is also carried by the first
event; an ``id:`` in the opening would be one more data-less event, so the start id is a comment.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

from aiohttp import web
from pydantic import BaseModel

from snapd.domain import Event, EventStream, LinkStatus, NodeInfo, Positions, Round, StreamReset
from snapd.formats import positions_to_json
from snapd.http import schemas as s
from snapd.http.keys import CLOSING_KEY, SERVICE_KEY, SETTINGS_KEY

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
    # Positions come from their one writer (the model only describes them), the rest from models.
    data = (
        positions_to_json(event.data)
        if isinstance(event.data, Positions)
        else event_model(event).model_dump_json()
    )
    return f"event: {event.kind}\n{id_line}data: {data}\n\n".encode()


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


def opening_comment(stream: EventStream) -> str:
    """The stream's first comment line: the boot id (the part of every event id before its
    last ``-``) and, for a stream that replays nothing, the last event published before it."""
    boot = stream.start_id.rpartition("-")[0]
    after = "" if stream.replayed else f", after {stream.start_id}"
    return f": boot {boot}{after}"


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
    response = web.StreamResponse(
        headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    )
    await response.prepare(request)
    if request.method == "HEAD":
        return response  # the headers say what the stream is; there is no body to wait for
    closed: asyncio.Future[Any] = asyncio.ensure_future(closing.wait())
    pending: asyncio.Future[Any] | None = None
    try:
        async with service.subscribe_events(last_event_id(request)) as stream:
            await response.write(f"retry: {RETRY_MS}\n{opening_comment(stream)}\n".encode())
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
                    await response.write(b": keepalive\n")
    except (ConnectionResetError, StopAsyncIteration):
        pass  # the client left, or the service ended the stream
    finally:
        for task in (pending, closed):
            if task is not None and not task.done():
                task.cancel()
                with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
                    await task
    return response
