"""An in-memory ``Service``: real behaviour (rounds, paging, conflicts, events), no daemon."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from dataclasses import replace
from datetime import UTC, datetime

from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, HistogramMetricFamily, Metric

from snapd.daemon.events import EventHub
from snapd.domain import (
    Anchor,
    Conflict,
    Event,
    EventStream,
    Health,
    InvalidRequest,
    MeasurementsPage,
    NodeInfo,
    NodePosition,
    Positions,
    Round,
    RoundRequest,
    RoundsPage,
    RoundState,
    Sample,
    UnknownRound,
)
from snapd.estimator import Calibration
from snapd.store import StoreError

T0 = datetime(2026, 12, 12, 8, 0, tzinfo=UTC)


class FakeService:
    """Three sensors, a link that tests can pull, and rounds that finish when told to."""

    def __init__(self) -> None:
        self.link_up = True
        self.hub = EventHub()
        self.rounds: dict[int, Round] = {}
        self.samples: dict[int, list[Sample]] = {}
        self.final: dict[int, Positions] = {}
        self.calibration = Calibration()
        self.anchors: list[Anchor] = []
        self.simulated = True
        self.fail_positions = False  # makes positions() raise: a bug the catch-all must contain
        self.store_full = False  # makes start_round() raise the store's error for a full disk
        self.current = Positions(
            nodes=(
                NodePosition(1, 0.0, 0.0),
                NodePosition(2, 4.0, 0.0, cov=((0.04, 0.0), (0.0, 0.0))),
                NodePosition(3, 1.0, 3.0, cov=((0.09, 0.01), (0.01, 0.16))),
                NodePosition(
                    4, 9.0, 9.0, cov=((4.0, 0.0), (0.0, 4.0)), localizable=False, flags=("too_few_links",)
                ),
            ),
            stage="streaming",
            round=None,
            updated_at=T0,
        )

    async def health(self) -> Health:
        active = next((r.id for r in self.rounds.values() if not r.state.final), None)
        return Health(
            link="up" if self.link_up else "down",
            serial="sim://paper-exp1",
            round=active,
            nodes=4,
            version="test",
        )

    async def nodes(self) -> Sequence[NodeInfo]:
        return [
            NodeInfo(id=i, last_seen=T0, battery_mv=3000, state="idle", relay=i == 1) for i in (1, 2, 3, 4)
        ]

    async def positions(self) -> Positions:
        if self.fail_positions:
            raise RuntimeError("estimator exploded")
        return self.current

    async def start_round(self, request: RoundRequest) -> Round:
        if self.store_full:
            raise StoreError("/state/snapd.sqlite3: no space left")
        if not self.link_up:
            raise Conflict("the serial link is down")
        running = [r for r in self.rounds.values() if not r.state.final]
        if running:
            raise Conflict(f"round {running[0].id} is {running[0].state.value}")
        number = len(self.rounds) + 1
        started = Round(
            id=number,
            state=RoundState.RUNNING,
            wire_id=number,
            polls=request.polls or 20,
            give_up=5 if request.give_up is None else request.give_up,
            continuous=request.continuous,
            started_at=T0,
        )
        self.rounds[number] = started
        self.samples[number] = []
        self.hub.publish(Event("round", started))
        return started

    def finish(self, round_id: int, samples: Sequence[Sample]) -> None:
        """Complete a round with these samples and publish its final positions."""
        self.samples[round_id] = list(samples)
        self.final[round_id] = replace(self.current, stage="final", round=round_id)
        self.current = self.final[round_id]
        self.rounds[round_id] = replace(self.rounds[round_id], state=RoundState.COMPLETE, ended_at=T0)
        self.hub.publish(Event("positions", self.current))
        self.hub.publish(Event("round", self.rounds[round_id]))

    async def stop_round(self, round_id: int) -> Round:
        found = await self.get_round(round_id)
        if found.state.final:
            return found
        stopped = replace(found, state=RoundState.STOPPED, reason="stopped on request", ended_at=T0)
        self.rounds[round_id] = stopped
        self.hub.publish(Event("round", stopped))
        return stopped

    async def list_rounds(self, after: str | None, limit: int) -> RoundsPage:
        newest_first = sorted(self.rounds.values(), key=lambda r: -r.id)
        if after is not None:
            if not after.isdigit():
                raise InvalidRequest(f"cursor {after!r} was not issued")
            newest_first = [r for r in newest_first if r.id < int(after)]
        page = newest_first[:limit]
        more = len(newest_first) > limit
        return RoundsPage(page, len(self.rounds), str(page[-1].id) if more else None)

    async def get_round(self, round_id: int) -> Round:
        if round_id not in self.rounds:
            raise UnknownRound(f"no round {round_id}")
        return self.rounds[round_id]

    async def round_positions(self, round_id: int) -> Positions:
        await self.get_round(round_id)
        if round_id not in self.final:
            raise Conflict(f"round {round_id} has no final positions")
        return self.final[round_id]

    async def measurements(self, round_id: int, after: str | None, limit: int) -> MeasurementsPage:
        await self.get_round(round_id)
        samples = self.samples[round_id]
        start = 0
        if after is not None:
            if not after.isdigit() or int(after) > len(samples):
                raise InvalidRequest(f"cursor {after!r} was not issued for round {round_id}")
            start = int(after)
        page = samples[start : start + limit]
        end = start + len(page)
        return MeasurementsPage(round_id, len(samples), page, str(end) if end < len(samples) else None)

    async def get_calibration(self) -> Calibration:
        return self.calibration

    async def put_calibration(self, calibration: Calibration) -> Calibration:
        self.calibration = calibration
        return calibration

    async def reset_calibration(self) -> Calibration:
        self.calibration = Calibration()
        return self.calibration

    async def get_anchors(self) -> Sequence[Anchor]:
        return self.anchors

    async def put_anchors(self, anchors: Sequence[Anchor]) -> Sequence[Anchor]:
        self.anchors = list(anchors)
        return self.anchors

    async def reset_anchors(self) -> Sequence[Anchor]:
        self.anchors = []
        return self.anchors

    def subscribe_events(
        self, last_event_id: str | None = None
    ) -> contextlib.AbstractAsyncContextManager[EventStream]:
        return self.hub.subscribe(last_event_id)

    async def truth(self) -> Sequence[Anchor] | None:
        return [Anchor(1, 0.0, 0.0), Anchor(2, 4.1, 0.0), Anchor(3, 1.1, 2.9)] if self.simulated else None

    def collector(self) -> FakeCollector:
        return FakeCollector(self)


class FakeCollector:
    """A few families of the kinds the daemon exposes, with values the tests can predict."""

    def __init__(self, service: FakeService) -> None:
        self.service = service

    def collect(self) -> Iterator[Metric]:
        yield CounterMetricFamily("snapd_link_frames_received", "Frames decoded from the relay.", value=42)
        rounds = CounterMetricFamily("snapd_rounds_ended", "Rounds ended, by final state.", labels=["state"])
        rounds.add_metric(
            ["complete"], sum(1 for r in self.service.rounds.values() if r.state.value == "complete")
        )
        yield rounds
        timing = HistogramMetricFamily(
            "snapd_estimator_update_duration_seconds", "Update times.", unit="seconds"
        )
        timing.add_metric([], [("0.1", 1.0), ("+Inf", 2.0)], sum_value=0.25)
        yield timing
        yield GaugeMetricFamily(
            "snapd_link_up", "1 while the link is up.", value=1.0 if self.service.link_up else 0.0
        )
        yield GaugeMetricFamily(
            "snapd_event_streams", "Open event streams.", value=self.service.hub.subscribers
        )
