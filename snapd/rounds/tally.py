"""The round engine's bookkeeping: each sweep's inbox and report counts, the round's progress.

``Sweep`` is one active sensor's turn: the RSSI_REPORTs and ACTIVE_DONE routed to it, in arrival
order, and marks that end the wait at once (the link went down, a stop was asked). ``Tally``
counts the round (samples, lost reports, sensors done and failed) and hands snapshots to the
round's observer.
"""

from __future__ import annotations

import asyncio

from snapd.domain import RoundProgress
from snapd.rounds.plan import Phase, RoundObserver
from snapd.wire import ActiveDone, RssiReport


class Mark:
    """An inbox entry that is not a message: it ends the wait for the sweep at once."""


LINK_LOST = Mark()
STOP = Mark()


class Sweep:
    """One active node's turn: its reports (consumed in arrival order) and its ACTIVE_DONE."""

    def __init__(self, node: int) -> None:
        self.node = node
        self.inbox: asyncio.Queue[RssiReport | ActiveDone | Mark] = asyncio.Queue()
        self.received_reports = 0
        self.highest_report = -1
        self.done: ActiveDone | None = None

    def forget_link_loss(self) -> None:
        """Drop the link-loss marks from the inbox (the link is back), keeping the rest."""
        kept = []
        while not self.inbox.empty():
            item = self.inbox.get_nowait()
            if item is not LINK_LOST:
                kept.append(item)
        for item in kept:
            self.inbox.put_nowait(item)

    def lost_reports(self) -> int:
        expected = self.done.reports if self.done is not None else self.highest_report + 1
        return max(0, expected - self.received_reports)


class Tally:
    """A round's counters; ``publish`` hands a snapshot to the observer."""

    def __init__(self, number: int, observer: RoundObserver, counters: dict[str, int]) -> None:
        self.number = number
        self.observer = observer
        self.counters = counters
        self.phase = Phase.DISCOVERING
        self.active: int | None = None
        self.total_nodes = 0
        self.done_nodes = 0
        self.samples = 0
        self.lost_before = 0
        self.failed_nodes: list[int] = []
        self.sweep: Sweep | None = None
        self.channel: int | None = None
        self.silent: dict[int, list[int]] = {}

    def end_sweep(self) -> None:
        if self.sweep is not None:
            lost = self.sweep.lost_reports()
            self.lost_before += lost
            self.counters["reports_lost"] += lost
        self.sweep = None
        self.done_nodes += 1

    def publish(self) -> RoundProgress:
        lost = self.lost_before + (self.sweep.lost_reports() if self.sweep is not None else 0)
        progress = RoundProgress(
            nodes_total=self.total_nodes,
            nodes_done=self.done_nodes,
            active=self.active,
            samples=self.samples,
            reports_lost=lost,
            failed_nodes=tuple(self.failed_nodes),
            channel=self.channel,
            silent=tuple((c, tuple(nodes)) for c, nodes in self.silent.items()),
        )
        self.observer.progress(self.number, self.phase, progress)
        return progress
