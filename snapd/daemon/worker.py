"""The daemon's estimators, run off the event loop: streaming updates and each round's batch solve.

``Tracker`` owns one worker *process* (numpy and the estimator's Python code would otherwise hold
the GIL against the event loop while a round streams). Every call runs there in the order it was
made, so the recursive estimator sees the samples in storage order; its state lives in the
worker. Results come back as ``service.Positions`` (the daemon's domain type). A worker that
dies is replaced at the next call; the stream then restarts from that call's samples.

When reports come faster than the worker applies them (a large network at the line's rate:
``positions()`` and shipping its result cost more than an update), the reports that arrive while
an update is running wait in one backlog and go to the worker together: it applies each of them
in order, as it would one by one, and computes the positions once for the lot. The estimate is
the same; only the intermediate positions nobody could have been shown in time are skipped, and
the queue cannot grow without bound.
"""

from __future__ import annotations

import asyncio
import bisect
import contextlib
import ctypes
import ctypes.util
import itertools
import logging
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from functools import partial

from snapd import estimator as est
from snapd.config import EstimatorSettings
from snapd.domain import CalibrationOrigin, Positions, Sample
from snapd.errors import SnapdError
from snapd.estimator import Calibration, RecursiveEstimator, RecursiveOptions
from snapd.formats import Stage, from_estimate
from snapd.logs import numeric_warnings_logged

log = logging.getLogger(__name__)

MIN_PLACED = 3
"""Streaming positions are published once this many sensors are localizable (a triangle)."""


class SolveFailed(SnapdError):
    """The batch solve could not place the sensors (the estimator's message)."""


def recursive_options(settings: EstimatorSettings) -> RecursiveOptions:
    """The recursive estimator's options from the same settings: its relinearization follows the
    batch solve's link mode (average and merge pool a pair's directions, separate keeps them
    apart), Huber threshold, offsets policy and the anchors' and offsets' priors."""
    return RecursiveOptions(
        link_mode="separate" if settings.bidirectional == "separate" else "merge",
        huber_k=None if settings.huber_k == "none" else settings.huber_k,
        offsets=settings.offsets,
        anchor_sigma_m=settings.anchor_sigma_m,
        offset_sigma_db=settings.offset_sigma_db,
    )


# -- in the worker process ----------------------------------------------------------------------

_stream: tuple[int, RecursiveEstimator] | None = None
"""The worker's recursive estimator and the round it streams (worker process only)."""


@dataclass(frozen=True, slots=True)
class _Result:
    positions: est.Positions | None
    seconds: float
    error: str | None = None
    report_errors: tuple[str, ...] = ()
    """Streaming: why each report that the estimator refused was refused (the others applied)."""


def _update_in_worker(
    round_id: int,
    reports: list[list[Sample]],
    calibration: Calibration,
    anchors: dict[int, tuple[float, float]],
    options: RecursiveOptions,
) -> _Result:
    """Reports, in order, into the round's recursive estimator (a fresh one for a new round),
    then its positions once."""
    global _stream
    started = time.perf_counter()
    refused: list[str] = []
    try:
        if _stream is None or _stream[0] != round_id:
            _stream = (round_id, RecursiveEstimator(calibration, anchors=anchors, options=options))
        estimator = _stream[1]
        with numeric_warnings_logged(log):
            for samples in reports:
                try:
                    estimator.update(samples, t=samples[-1].t)
                except SnapdError as err:
                    refused.append(str(err))
            if len(refused) == len(reports):  # nothing new to show
                return _Result(None, time.perf_counter() - started, report_errors=tuple(refused))
            result = estimator.positions()
    except SnapdError as err:
        return _Result(None, time.perf_counter() - started, str(err), tuple(refused))
    # Until the stream has laid out a triangle, its positions say nothing: the last ones stand.
    placed = sum(1 for n in result.nodes if n.localizable)
    positions = result if placed >= MIN_PLACED else None
    return _Result(positions, time.perf_counter() - started, report_errors=tuple(refused))


def _solve_in_worker(
    samples: list[Sample],
    calibration: Calibration,
    anchors: dict[int, tuple[float, float]],
    options: est.LocateOptions,
) -> _Result:
    started = time.perf_counter()
    try:
        with numeric_warnings_logged(log):
            result = est.locate(samples, calibration, anchors=anchors, options=options)
    except SnapdError as err:
        return _Result(None, time.perf_counter() - started, str(err))
    return _Result(result, time.perf_counter() - started)


def _warm_up() -> None:
    """Nothing: the first call starts the worker, which imports the estimator."""


def _init_worker(daemon_pid: int) -> None:
    """Make the worker die with the daemon, even a SIGKILLed one (Linux: PR_SET_PDEATHSIG)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the daemon's to handle
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    if os.getppid() != daemon_pid:  # the daemon died before the line above ran
        os._exit(0)


_PR_SET_PDEATHSIG = 1

# The estimator worker's BLAS runs on one thread. Its work is many small dense products (the
# recursive update's down-dates, 2 x 2 to 100 x 100 blocks) on a machine whose other core runs the
# event loop: OpenBLAS's thread pool then mostly waits for a core (docs/benchmarks.md, "Recursive
# update per RSSI_REPORT": 1.36 ms per report with the default threads under load, 0.54 ms of CPU
# with one). A value already in the environment (the unit's Environment=, the shell) is kept.
WORKER_BLAS_THREADS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# -- in the daemon --------------------------------------------------------------------------------


SOLVE_BUCKETS_S = (0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0)
"""Upper bounds of the batch solve's histogram: 5 sensors take tens of ms, 3000 tens of seconds."""
UPDATE_BUCKETS_S = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0)
"""Upper bounds of the streaming update's histogram."""


@dataclass(slots=True)
class _Batch:
    """Reports of one round for one update job: a report alone, or those that waited while an
    update ran (the backlog)."""

    round_id: int
    reports: list[list[Sample]]
    on_positions: Callable[[Positions], None]
    used: tuple[Calibration, CalibrationOrigin]


@dataclass(slots=True)
class Timing:
    """A histogram of durations, for /metrics: how many took at most each bound, and the total."""

    bounds: tuple[float, ...]
    """Upper bounds in seconds, increasing; a duration above the last counts only in the total."""
    counts: list[int] = field(default_factory=list)
    """Durations in each bucket (not cumulative): ``counts[i]`` took more than ``bounds[i - 1]``
    and at most ``bounds[i]``."""
    seconds: float = 0.0
    count: int = 0

    def __post_init__(self) -> None:
        if list(self.bounds) != sorted(set(self.bounds)):
            raise ValueError(f"histogram bounds must increase: {self.bounds}")
        self.counts = [0] * len(self.bounds)

    def add(self, seconds: float) -> None:
        self.seconds += seconds
        self.count += 1
        index = bisect.bisect_left(self.bounds, seconds)
        if index < len(self.bounds):
            self.counts[index] += 1

    def cumulative(self) -> list[tuple[float, int]]:
        """(bound, durations at most that bound) for each bound, as Prometheus' buckets are."""
        return list(zip(self.bounds, itertools.accumulate(self.counts), strict=True))


class Tracker:
    """Streaming updates and batch solves in one worker process; see the module docstring."""

    def __init__(
        self,
        calibration: Calibration,
        anchors: Mapping[int, tuple[float, float]],
        settings: EstimatorSettings,
        *,
        origin: Callable[[], CalibrationOrigin] = CalibrationOrigin,
    ) -> None:
        self.calibration = calibration
        self._origin = origin  # where the calibration in use came from (the daemon keeps it)
        self.anchors = dict(anchors)
        self.settings = settings
        self._executor = self._new_executor()
        self.solve_timing = Timing(SOLVE_BUCKETS_S)
        self.update_timing = Timing(UPDATE_BUCKETS_S)
        self.failures = 0
        self.worker_restarts = 0
        self._pending: set[asyncio.Future[_Result]] = set()
        self._backlog: _Batch | None = None  # reports waiting for the running update
        self.reports_fed = 0
        self.reports_batched = 0
        """Reports that waited in a backlog and went to the worker with others (see the module)."""

    def warm_up(self) -> None:
        """Start the worker now (it imports the estimator), rather than at the first report."""
        self._executor.submit(_warm_up)

    @staticmethod
    def _new_executor() -> ProcessPoolExecutor:
        # The spawned worker inherits the daemon's environment when it starts (at the first
        # submit), before it imports numpy: one BLAS thread unless the user chose otherwise.
        for name, value in WORKER_BLAS_THREADS.items():
            os.environ.setdefault(name, value)
        # spawn, not fork: the daemon has threads (the store's) that a fork would copy mid-state.
        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_worker,
            initargs=(os.getpid(),),
        )

    def use(
        self,
        *,
        calibration: Calibration | None = None,
        anchors: Mapping[int, tuple[float, float]] | None = None,
    ) -> None:
        """Calibration and anchors for the next round's stream and solve."""
        if calibration is not None:
            self.calibration = calibration
        if anchors is not None:
            self.anchors = dict(anchors)

    def feed(
        self, round_id: int, samples: Sequence[Sample], on_positions: Callable[[Positions], None]
    ) -> None:
        """Queue one report's stored samples for the recursive estimator (never blocks).

        Its positions (stage ``streaming``) go to ``on_positions`` (the caller's) on the event loop
        once at least ``MIN_PLACED`` sensors are localizable; until then the previous positions
        (the last round's final ones) stay on the API.
        """
        if not self.settings.streaming or not samples:
            return
        self.reports_fed += 1
        if not self._pending:
            self._send_updates(_Batch(round_id, [list(samples)], on_positions, self._used()))
            return
        # An update is running: this report waits for it, with any others that come meanwhile.
        backlog = self._backlog
        if backlog is not None and backlog.round_id != round_id:
            self._flush_backlog()  # the old round's reports keep their place before the new one's
            backlog = None
        if backlog is None:
            self._backlog = _Batch(round_id, [list(samples)], on_positions, self._used())
        else:
            backlog.reports.append(list(samples))

    def _flush_backlog(self) -> None:
        if self._backlog is not None:
            backlog, self._backlog = self._backlog, None
            self.reports_batched += len(backlog.reports)
            self._send_updates(backlog)

    def _send_updates(self, batch: _Batch) -> None:
        job = partial(
            _update_in_worker,
            batch.round_id,
            batch.reports,
            self.calibration,
            dict(self.anchors),
            recursive_options(self.settings),
        )
        future = self._submit(job)
        self._pending.add(future)
        future.add_done_callback(partial(self._updated, batch.round_id, batch.on_positions, batch.used))

    def _used(self) -> tuple[Calibration, CalibrationOrigin]:
        """The calibration a job is sent with, and its origin: what its positions say they used."""
        return self.calibration, self._origin()

    def _updated(
        self,
        round_id: int,
        on_positions: Callable[[Positions], None],
        used: tuple[Calibration, CalibrationOrigin],
        future: asyncio.Future[_Result],
    ) -> None:
        self._pending.discard(future)
        if future.cancelled():
            return
        if not self._pending:
            self._flush_backlog()  # before these positions go out: the worker is busy again at once
        err = future.exception()
        if err is not None:
            self.failures += 1
            log.warning("round %d: streaming update failed: %s", round_id, err)
            return
        result = future.result()
        self.update_timing.add(result.seconds)
        for reason in result.report_errors:
            self.failures += 1
            log.warning("round %d: streaming update failed: %s", round_id, reason)
        if result.error is not None:
            self.failures += 1
            log.warning("round %d: streaming update failed: %s", round_id, result.error)
        elif result.positions is not None:
            on_positions(self._served(result.positions, "streaming", round_id, used))

    async def solve(self, round_id: int, samples: Sequence[Sample]) -> Positions:
        """The round's batch solve (stage ``final``), after every update queued before it.

        Raises SolveFailed with the estimator's reason.
        """
        self._flush_backlog()  # the stream's last reports go before the solve, whose result follows them
        used = self._used()
        job = partial(
            _solve_in_worker,
            list(samples),
            used[0],
            dict(self.anchors),
            self.settings.locate_options(),
        )
        try:
            result = await self._submit(job)
        except BrokenProcessPool as err:
            self.failures += 1
            raise SolveFailed(f"the estimator's worker process died: {err}") from None
        self.solve_timing.add(result.seconds)
        if result.error is not None or result.positions is None:
            self.failures += 1
            raise SolveFailed(result.error or "no positions")
        # Its scale_known says whether the scale is a guess; the daemon's per-round note on the
        # default model logs it (Daemon._calibration_note).
        return self._served(result.positions, "final", round_id, used)

    @staticmethod
    def _served(
        result: est.Positions, stage: Stage, round_id: int, used: tuple[Calibration, CalibrationOrigin]
    ) -> Positions:
        """The estimator's result as served: what ``snapd locate`` writes for the same solve."""
        return from_estimate(result, stage=stage, calibration=used[0], origin=used[1], round_id=round_id)

    def _submit(self, job: Callable[[], _Result]) -> asyncio.Future[_Result]:
        loop = asyncio.get_running_loop()
        try:
            return loop.run_in_executor(self._executor, job)
        except BrokenProcessPool:
            log.error("the estimator's worker process died: starting another")
            self.worker_restarts += 1
            self._executor.shutdown(wait=False, cancel_futures=True)
            self._executor = self._new_executor()
            return loop.run_in_executor(self._executor, job)

    async def close(self) -> None:
        """Drop queued streaming updates, let the running call finish, stop the worker."""
        self._backlog = None
        for future in list(self._pending):
            future.cancel()
        loop = asyncio.get_running_loop()
        with contextlib.suppress(BrokenProcessPool):
            await loop.run_in_executor(None, partial(self._executor.shutdown, wait=True, cancel_futures=True))
