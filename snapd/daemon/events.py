"""``EventHub``: the daemon's events, numbered, fanned out to every subscriber, the newest kept
for clients that reconnect.

Every published event gets the id ``"<boot>-<n>"``: ``n`` counts from 1 in this process, ``boot``
is a random token drawn when the hub is made, so once per daemon process. A client resuming
from an id (SSE ``Last-Event-ID``) gets the events after it from the replay buffer (the last
``replay`` events), or, when that cannot be done without a gap, one ``reset`` event
(``StreamReset``) telling it to re-fetch the state: its id is another boot's (the daemon restarted
and the events of the old process are gone), it is older than the buffer, or it was never issued.

Why a boot token rather than a counter persisted in the store: the buffer lives in memory, so
after a restart no old event can be replayed whatever the numbering; what a client needs is to
learn that it missed events, and a token of its own per process says so without a database write
per event (or a clock that may step back on a device without a real-time clock). The token is
64 random bits: two processes drawing the same one is not a practical concern.

A subscriber's queue is bounded: one that falls ``queue_size`` events behind is ended (counted
in ``lagged``) rather than silently losing events; its client reconnects and resumes from the
buffer like after a network blip.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import re
import secrets
from collections import deque
from collections.abc import AsyncIterator, Iterable
from dataclasses import replace

from snapd.domain import Event, ResetReason, StreamReset

_ID = re.compile(r"([0-9a-f]{1,32})-([0-9]{1,19})")


def parse_event_id(text: str) -> tuple[str, int] | None:
    """``"<boot>-<n>"`` -> (boot, n); None for text that is not an id of that form."""
    found = _ID.fullmatch(text.strip())
    return None if found is None else (found.group(1), int(found.group(2)))


class EventHub:
    """Fan-out of events with ids and a replay buffer (see the module docstring).

    ``publish`` never blocks and never raises; ``subscribe(last_event_id)`` is the
    ``Service.subscribe_events`` of the daemon.
    """

    def __init__(self, *, queue_size: int = 256, replay: int = 1000, boot: str | None = None) -> None:
        if queue_size < 1 or replay < 0:
            raise ValueError(f"queue_size must be at least 1 and replay at least 0 ({queue_size}, {replay})")
        self.boot = boot if boot is not None else secrets.token_hex(8)
        if parse_event_id(f"{self.boot}-0") is None:
            raise ValueError(f"boot token {self.boot!r} is not lowercase hex")
        self._queue_size = queue_size
        self._seq = 0
        self._replay: deque[Event] = deque(maxlen=replay)
        self._subscriptions: set[Subscription] = set()
        self.lagged = 0  # streams ended because they fell queue_size events behind
        self.resumed = 0  # subscriptions that continued from a client's id
        self.resets = 0  # subscriptions that could not, and got a reset event

    @property
    def dropped(self) -> int:
        """Streams that missed events: one ended for lagging (it resumes from its last id)."""
        return self.lagged

    @property
    def subscribers(self) -> int:
        return len(self._subscriptions)

    @property
    def last_id(self) -> str:
        """The id of the newest event (``"<boot>-0"`` before the first)."""
        return f"{self.boot}-{self._seq}"

    @property
    def replay_size(self) -> int:
        return self._replay.maxlen or 0

    def publish(self, event: Event) -> Event:
        """Number the event, keep it for replay, queue it for every subscriber; the numbered event."""
        self._seq += 1
        stamped = replace(event, id=self.last_id)
        self._replay.append(stamped)
        for sub in list(self._subscriptions):
            if not sub.offer(stamped):
                self._subscriptions.discard(sub)
                self.lagged += 1
        return stamped

    @contextlib.asynccontextmanager
    async def subscribe(self, last_event_id: str | None = None) -> AsyncIterator[Subscription]:
        """The events after ``last_event_id`` (None or "": only those published from now on)."""
        # The backlog and the registration happen with no await between them: no event can
        # fall between the replayed ones and the live ones.
        backlog = self._backlog(last_event_id) if last_event_id else []
        sub = Subscription(self._queue_size, backlog, start_id=self.last_id)
        self._subscriptions.add(sub)
        try:
            yield sub
        finally:
            self._subscriptions.discard(sub)

    def _backlog(self, last_event_id: str) -> list[Event]:
        parsed = parse_event_id(last_event_id)
        if parsed is None:
            return [self._reset("unknown_id", "that is not an event id this daemon issues")]
        boot, seq = parsed
        if boot != self.boot:
            return [self._reset("restarted", "the daemon restarted since that event: re-fetch the state")]
        if seq > self._seq:
            return [self._reset("unknown_id", "no event has that id yet")]
        oldest = self._seq - len(self._replay) + 1  # the id number of the first event kept
        if seq < oldest - 1:
            return [
                self._reset(
                    "too_old",
                    f"the {self._seq - seq} events since are more than the {self.replay_size} kept"
                    " (http.sse_replay_events): re-fetch the state",
                )
            ]
        self.resumed += 1
        return list(itertools.islice(self._replay, seq - oldest + 1, None))

    def _reset(self, reason: ResetReason, detail: str) -> Event:
        self.resets += 1
        # Its id is the newest: a client that reconnects after re-fetching continues from here.
        return Event("reset", StreamReset(reason, detail), id=self.last_id)


class Subscription:
    """One subscriber's ``EventStream``: its backlog, then its queue. Unlike an async generator it
    survives a cancelled ``__anext__`` (a reader waiting with a timeout), which loses no event."""

    def __init__(self, queue_size: int, backlog: Iterable[Event], *, start_id: str) -> None:
        self._backlog = deque(backlog)
        self._queue: asyncio.Queue[Event] = asyncio.Queue(maxsize=queue_size)
        self._ended = False
        self._start_id = start_id
        self._replayed = len(self._backlog)

    @property
    def start_id(self) -> str:
        return self._start_id

    @property
    def replayed(self) -> int:
        return self._replayed

    def offer(self, event: Event) -> bool:
        """Queue the event; False (and the stream ends after what it has) when the queue is full."""
        if self._ended or self._queue.full():
            self._ended = True
            return False
        self._queue.put_nowait(event)
        return True

    def __aiter__(self) -> Subscription:
        return self

    async def __anext__(self) -> Event:
        if self._backlog:
            return self._backlog.popleft()
        if self._ended and self._queue.empty():
            raise StopAsyncIteration
        return await self._queue.get()
