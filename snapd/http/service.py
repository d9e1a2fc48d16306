"""The daemon as the HTTP layer sees it: the ``Service`` protocol.

``snapd.http`` talks to the daemon only through ``Service``; the daemon (``snapd.daemon.core``)
implements it, and tests implement it in memory. Methods are coroutines so that an implementation
may read the store on a worker thread; none of them may block the event loop. Errors are those of
``snapd.domain``.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from typing import Protocol

from prometheus_client.registry import Collector

from snapd.domain import (
    Anchor,
    EventStream,
    Health,
    MeasurementsPage,
    NodeInfo,
    Positions,
    Round,
    RoundRequest,
    RoundsPage,
)
from snapd.estimator import Calibration


class Service(Protocol):
    """What the HTTP layer needs from the daemon. Every method is cheap or runs off the loop."""

    async def health(self) -> Health: ...

    async def nodes(self) -> Sequence[NodeInfo]: ...

    async def positions(self) -> Positions:
        """The latest positions (streaming during a round, final after it)."""
        ...

    async def start_round(self, request: RoundRequest) -> Round:
        """Accept a round (pending or running); ``Conflict`` while another runs or the link is down."""
        ...

    async def stop_round(self, round_id: int) -> Round:
        """Stop it (SET_PASSIVE) and return its state; stopping a finished round returns it as is."""
        ...

    async def list_rounds(self, after: str | None, limit: int) -> RoundsPage:
        """Up to ``limit`` stored rounds, newest first, older than the cursor ``after`` (None:
        from the newest); ``InvalidRequest`` for a cursor it did not issue."""
        ...

    async def get_round(self, round_id: int) -> Round: ...

    async def round_positions(self, round_id: int) -> Positions:
        """The final positions of that round; ``Conflict`` if it has none (yet)."""
        ...

    async def measurements(self, round_id: int, after: str | None, limit: int) -> MeasurementsPage:
        """Samples of a round after the cursor; ``InvalidRequest`` for a cursor it did not issue."""
        ...

    async def get_calibration(self) -> Calibration: ...

    async def put_calibration(self, calibration: Calibration) -> Calibration:
        """Use and persist it; returns what is now in use."""
        ...

    async def reset_calibration(self) -> Calibration:
        """Forget the stored one: back to the one a start would use without it (the file handed
        over, else the scenario's, else the default); returns it."""
        ...

    async def get_anchors(self) -> Sequence[Anchor]: ...

    async def put_anchors(self, anchors: Sequence[Anchor]) -> Sequence[Anchor]:
        """Replace the anchors (an empty list means none: relative frame)."""
        ...

    async def reset_anchors(self) -> Sequence[Anchor]:
        """No anchors (the relative frame), kept so; returns them (none)."""
        ...

    def subscribe_events(
        self, last_event_id: str | None = None
    ) -> contextlib.AbstractAsyncContextManager[EventStream]:
        """``async with service.subscribe_events(last_id) as events: async for event in events:``;
        leaving the block unsubscribes. ``last_event_id`` (a client's SSE ``Last-Event-ID``)
        asks for the events after it. ``snapd.daemon.events.EventHub.subscribe`` implements it."""
        ...

    async def truth(self) -> Sequence[Anchor] | None:
        """The simulated network's true positions (for the map page); None on a real network."""
        ...

    def collector(self) -> Collector:
        """The daemon's metrics as a prometheus_client collector (link, frames, rounds, estimator
        timings); read at every scrape, on the event loop (it must not block)."""
        ...
