"""The daemon's estimators, run off the event loop: streaming updates and each round's batch solve.

``Tracker`` owns one worker thread. Every call that touches an estimator runs there, in the order
it was made, so the recursive estimator sees the samples in storage order and the event loop
never waits for numpy. Results come back as ``service.Positions`` (the daemon's domain type).
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import partial
from typing import Literal

from snapd.config import EstimatorSettings
from snapd.errors import SnapdError
from snapd.estimator import api as est
from snapd.estimator.calibration import Calibration
from snapd.estimator.streaming import RecursiveEstimator, RecursiveOptions
from snapd.files import Sample
from snapd.service import NodePosition, Positions

log = logging.getLogger(__name__)

Stage = Literal["streaming", "final"]


def locate_options(settings: EstimatorSettings) -> est.LocateOptions:
    """The batch solve's options from the ``[estimator]`` settings."""
    bidirectional: est.Bidirectional = "merge" if settings.bidirectional == "pool" else settings.bidirectional
    return est.LocateOptions(
        start=settings.start,
        bidirectional=bidirectional,
        huber_k=1.345 if settings.loss == "huber" else None,
        offsets="auto" if settings.node_offsets else "off",
    )


def to_service(result: est.Positions, *, stage: Stage, round_id: int | None) -> Positions:
    """The estimator's result as the daemon's ``Positions`` (INTERFACE.md's positions JSON)."""
    nodes = tuple(
        NodePosition(
            id=n.id,
            x=float(n.x),
            y=float(n.y),
            cov=((float(n.cov[0][0]), float(n.cov[0][1])), (float(n.cov[1][0]), float(n.cov[1][1]))),
            localizable=n.localizable,
            flags=tuple(n.flags),
        )
        for n in sorted(result.nodes, key=lambda n: n.id)
    )
    return Positions(
        nodes=nodes, frame=result.frame, stage=stage, round=round_id, updated_at=datetime.now(UTC)
    )


@dataclass(slots=True)
class Timing:
    """A summary without quantiles, for /metrics: seconds spent and how many calls."""

    seconds: float = 0.0
    count: int = 0

    def add(self, seconds: float) -> None:
        self.seconds += seconds
        self.count += 1


class Tracker:
    """Batch solves (and, when configured, streaming updates) on one worker thread."""

    def __init__(
        self,
        calibration: Calibration,
        anchors: Mapping[int, tuple[float, float]],
        settings: EstimatorSettings,
        *,
        on_positions: Callable[[Positions], None],
    ) -> None:
        self.calibration = calibration
        self.anchors = dict(anchors)
        self.settings = settings
        self._on_positions = on_positions
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="snapd-estimator")
        self.solve_timing = Timing()
        self.update_timing = Timing()
        self.failures = 0
        self._streaming: tuple[int, RecursiveEstimator] | None = None
        self._pending: set[Future[None]] = set()

    # -- configuration (takes effect for the next round) ---------------------------------------

    def use(
        self,
        *,
        calibration: Calibration | None = None,
        anchors: Mapping[int, tuple[float, float]] | None = None,
    ) -> None:
        if calibration is not None:
            self.calibration = calibration
        if anchors is not None:
            self.anchors = dict(anchors)

    # -- a round ---------------------------------------------------------------------------------

    def feed(self, round_id: int, samples: Sequence[Sample]) -> None:
        """Queue one report's stored samples for the recursive estimator (never blocks).

        Each round streams into a fresh estimator; its positions (stage ``streaming``) come back
        through ``on_positions`` on the event loop once it has laid out some sensors.
        """
        if not self.settings.streaming or not samples:
            return
        loop = asyncio.get_running_loop()
        job = partial(self._update, loop, round_id, list(samples), self.calibration, dict(self.anchors))
        future = self._executor.submit(job)
        self._pending.add(future)
        future.add_done_callback(self._pending.discard)

    def _update(
        self,
        loop: asyncio.AbstractEventLoop,
        round_id: int,
        samples: list[Sample],
        calibration: Calibration,
        anchors: dict[int, tuple[float, float]],
    ) -> None:
        started = time.perf_counter()
        try:
            if self._streaming is None or self._streaming[0] != round_id:
                options = RecursiveOptions(
                    link_mode="separate" if self.settings.bidirectional == "separate" else "merge"
                )
                self._streaming = (
                    round_id,
                    RecursiveEstimator(calibration, anchors=anchors, options=options),
                )
            estimator = self._streaming[1]
            estimator.update(samples, t=samples[-1].t)
            result = estimator.positions()
        except SnapdError as err:
            self.failures += 1
            log.warning("round %d: streaming update failed: %s", round_id, err)
            return
        except Exception:  # a bug in one update must not stop the stream
            self.failures += 1
            log.exception("round %d: streaming update failed", round_id)
            return
        finally:
            self.update_timing.add(time.perf_counter() - started)
        if result.nodes:
            positions = to_service(result, stage="streaming", round_id=round_id)
            loop.call_soon_threadsafe(self._on_positions, positions)

    async def solve(self, round_id: int, samples: Sequence[Sample]) -> Positions:
        """The round's batch solve (stage ``final``); raises SnapdError if it cannot be solved."""
        loop = asyncio.get_running_loop()
        job = partial(self._solve, round_id, list(samples), self.calibration, dict(self.anchors))
        return await loop.run_in_executor(self._executor, job)

    def _solve(
        self,
        round_id: int,
        samples: list[Sample],
        calibration: Calibration,
        anchors: dict[int, tuple[float, float]],
    ) -> Positions:
        started = time.perf_counter()
        try:
            result = est.locate(samples, calibration, anchors=anchors, options=locate_options(self.settings))
        except SnapdError:
            self.failures += 1
            raise
        finally:
            self.solve_timing.add(time.perf_counter() - started)
        return to_service(result, stage="final", round_id=round_id)

    async def close(self) -> None:
        """Let queued work finish, then stop the thread."""
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, partial(self._executor.shutdown, wait=True))
