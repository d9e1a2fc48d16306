"""The rounds the API asks for: one at a time, stored as they go, solved when they end.

``RoundScheduler`` owns the task of the round in progress (a continuous series is one task that
runs round after round). It is the rotation's ``RoundObserver``: every new sample is committed to
the store first, then handed to the tracker; progress is kept in memory, published as events
and written to the store by a coalescing flusher. A round that every sensor took its turn in is
batch-solved; it becomes ``complete`` only once its final positions are stored.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime

from snapd.config import RoundSettings
from snapd.daemon.events import EventHub
from snapd.daemon.worker import Tracker
from snapd.domain import (
    Conflict,
    Event,
    InvalidRequest,
    NodeState,
    Positions,
    Round,
    RoundProgress,
    RoundRequest,
    RoundState,
    Sample,
    UnknownRound,
)
from snapd.errors import SnapdError
from snapd.rounds import LinkWatch, Phase, Rotation, RoundPlan
from snapd.store import AsyncStore, Store, StoreError
from snapd.wire import LinkState

log = logging.getLogger(__name__)

SOLVE_FAILED = "solve_failed"
SHUTDOWN = "shutdown"
STORE_FAILED = "store_failed"
"""A sample could not be committed (disk full, read-only): the round ends, failed, at once."""


@dataclass(slots=True)
class _Run:
    """One round in progress (in memory, ahead of the store)."""

    round: Round
    plan: RoundPlan
    dirty: asyncio.Event = field(default_factory=asyncio.Event)
    stop_requested: bool = False
    active: int | None = None
    store_error: str | None = None


class RoundScheduler:
    """Starts, stops and records rounds; see the module docstring."""

    def __init__(
        self,
        store: AsyncStore,
        rotation: Rotation,
        tracker: Tracker,
        link: LinkWatch,
        hub: EventHub,
        settings: RoundSettings,
        *,
        discovery_lock: asyncio.Lock,
        flush_interval_s: float = 0.5,
        stop_wait_s: float = 5.0,
    ) -> None:
        self._store = store
        self._rotation = rotation
        self._tracker = tracker
        self._link = link
        self._hub = hub
        self.settings = settings
        self._discovery_lock = discovery_lock
        self._flush_interval_s = flush_interval_s
        self._stop_wait_s = stop_wait_s
        self._run: _Run | None = None
        self._unrecorded: dict[int, Round] = {}
        """Rounds whose end the store refused (disk full): shown from memory, written later."""
        self._task: asyncio.Task[None] | None = None
        self._series_stopped = False
        self._closing = False
        self.positions = Positions()
        self._last_failed: set[int] = set()
        self.on_nodes_changed: Callable[[Sequence[int]], None] = lambda ids: None
        """Called with the sensors whose state in the round changed (active, passive, failed)."""
        self.calibration_note: Callable[[], str | None] = lambda: None
        """A warning logged as each round starts (the default model in use), or None."""
        self.rounds_by_outcome: dict[str, int] = {s.value: 0 for s in RoundState if s.final}

    # -- what the API sees ---------------------------------------------------------------------

    @property
    def current(self) -> Round | None:
        return self._run.round if self._run is not None else None

    @property
    def active_node(self) -> int | None:
        return self._run.active if self._run is not None else None

    def node_state(self, node: int) -> NodeState:
        """``active``, ``passive`` (in the running round), ``failed`` (in the running or the
        last round) or ``idle``."""
        run = self._run
        running = run is not None and not run.round.state.final
        if running and run is not None and node == run.active:
            return "active"
        failed = set(run.round.progress.failed_nodes) if running and run is not None else self._last_failed
        if node in failed:
            return "failed"
        return "passive" if running else "idle"

    @property
    def alive(self) -> bool:
        """False if the round task died of a bug (the watchdog then stops pinging)."""
        task = self._task
        return task is None or not task.done() or task.cancelled() or task.exception() is None

    async def get_round(self, round_id: int) -> Round:
        run = self._run
        if run is not None and run.round.id == round_id:
            return run.round
        if round_id in self._unrecorded:
            return self._unrecorded[round_id]
        found = await self._store.call(Store.get_round, round_id)
        if found is None:
            raise UnknownRound(f"no round {round_id}")
        return found

    async def list_rounds(self, before: int | None, limit: int) -> tuple[list[Round], int | None, int]:
        """A page of rounds below ``before``, newest first (the live state of the running one),
        its next cursor and the number of rounds stored."""
        rounds, cursor = await self._store.call(Store.rounds_page, before, limit)
        total = await self._store.call(Store.count_rounds)
        run = self._run
        live = {**self._unrecorded, **({run.round.id: run.round} if run is not None else {})}
        return [live.get(r.id, r) for r in rounds], cursor, total

    async def start_round(self, request: RoundRequest) -> Round:
        """Accept a round (``pending`` until it runs); Conflict while one runs or the link is down."""
        run, task = self._run, self._task
        if run is not None and task is not None and run.round.state.final and not self._continues(run):
            # The round has ended; its task is only recording that. (Its own failure is the
            # watchdog's business, through ``alive``: not a reason to refuse this request.)
            with contextlib.suppress(Exception):
                await asyncio.shield(task)
        if self._run is not None:
            current = self._run.round
            raise Conflict(f"round {current.id} is {current.state.value}: stop it first")
        if self._link.state is not LinkState.UP:
            raise Conflict("the link to the relay is down")
        polls = request.polls if request.polls is not None else self.settings.polls
        give_up = request.give_up if request.give_up is not None else self.settings.give_up
        if not 1 <= polls <= 65535:
            raise InvalidRequest(f"polls must be in 1..65535, not {polls}")
        if not 0 <= give_up <= 255:
            raise InvalidRequest(f"give_up must be in 0..255, not {give_up}")
        channels = tuple(request.channels if request.channels is not None else self.settings.channels)
        bad = [c for c in channels if not 1 <= c <= 255]
        if bad:
            raise InvalidRequest(f"channels are labels 1..255, not {bad[0]}")
        if len(set(channels)) != len(channels):
            raise InvalidRequest(f"a channel appears twice in {list(channels)}")
        plan = RoundPlan(polls=polls, give_up=give_up, channels=channels)
        try:
            for unrecorded in list(self._unrecorded.values()):
                await self._persist(_Run(round=unrecorded, plan=plan))
                del self._unrecorded[unrecorded.id]
            run = await self._create(plan, continuous=request.continuous)
        except StoreError as err:
            raise Conflict(f"cannot record a new round: {err}") from None
        self._series_stopped = False
        self._task = asyncio.get_running_loop().create_task(self._series(run), name=f"round {run.round.id}")
        return run.round

    def _continues(self, run: _Run) -> bool:
        """A continuous series goes on after this round."""
        return run.round.continuous and run.round.state is RoundState.COMPLETE and not self._series_stopped

    async def stop_round(self, round_id: int) -> Round:
        """Stop the round (SET_PASSIVE); waits up to ``stop_wait_s`` for it to end."""
        run = self._run
        if run is None or run.round.id != round_id:
            return await self.get_round(round_id)  # finished already (or unknown: 404)
        run.stop_requested = True
        self._series_stopped = True
        self._rotation.request_stop()
        task = self._task
        if task is not None:
            # Not ended in time, or its task died of a bug (``alive`` tells the watchdog):
            # either way the answer is the round as it stands.
            with contextlib.suppress(Exception):
                async with asyncio.timeout(self._stop_wait_s):
                    await asyncio.shield(task)
        return await self.get_round(round_id)

    async def close(self) -> None:
        """Stop the round in progress (SET_PASSIVE, recorded ``stopped``) and await its task."""
        self._closing = True
        run, task = self._run, self._task
        if run is None or task is None:
            return
        run.stop_requested = True
        self._series_stopped = True
        self._rotation.request_stop()
        try:
            async with asyncio.timeout(self._stop_wait_s):
                await asyncio.shield(task)
        except TimeoutError:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        except Exception:  # the round task died of a bug: say so, and let the stop go on
            log.exception("the round task had died")

    # -- the round task --------------------------------------------------------------------------

    async def _create(self, plan: RoundPlan, *, continuous: bool) -> _Run:
        created = await self._store.call(
            Store.create_round,
            polls=plan.polls,
            give_up=plan.give_up,
            tx_power=self._rotation.settings.tx_power or None,
            continuous=continuous,
            calibration=self._tracker.calibration,
            channels=plan.channels,
        )
        run = _Run(round=created, plan=replace(plan, wire_id=created.wire_id))
        self._run = run
        self._publish(run)
        return run

    async def _series(self, run: _Run) -> None:
        """One round, or round after round while continuous and not stopped."""
        try:
            while True:
                ok = await self._one(run)
                if not (run.round.continuous and ok and not self._series_stopped):
                    return
                gap = self.settings.continuous_gap_s
                if gap > 0:
                    await asyncio.sleep(gap)
                if self._series_stopped:
                    return
                failed = bool(run.round.progress.failed_nodes)
                plan = replace(run.plan, rediscover=failed)  # a sensor lost: look again
                run = await self._create(plan, continuous=True)
        finally:
            self._run = None

    async def _one(self, run: _Run) -> bool:
        """Run, solve and record one round; True if it completed."""
        flusher = asyncio.get_running_loop().create_task(self._flush(run), name=f"flush round {run.round.id}")
        reason: str | None
        try:
            async with self._discovery_lock:  # pending while a discovery is under way
                if run.stop_requested:  # stopped while pending: it never ran
                    state, reason = RoundState.STOPPED, SHUTDOWN if self._closing else "stopped"
                else:
                    note = self.calibration_note()
                    if note is not None:
                        log.warning("round %d: %s", run.round.id, note)
                    outcome = await self._rotation.run_round(run.round.id, run.plan, _Observer(self, run))
                    state, reason = outcome.state, outcome.reason
                    if run.store_error is not None:
                        state, reason = RoundState.FAILED, STORE_FAILED
            if state is RoundState.COMPLETE:
                state, reason = await self._solve(run)
            elif state is RoundState.STOPPED and self._closing:
                reason = SHUTDOWN
        except asyncio.CancelledError:
            self._finish(run, RoundState.STOPPED, SHUTDOWN)
            await asyncio.shield(self._persist(run))
            raise
        finally:
            flusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await flusher
        self._finish(run, state, reason)
        try:
            await self._persist(run)
        except StoreError as err:
            log.error("round %d: its end (%s) cannot be recorded: %s", run.round.id, state.value, err)
            self._unrecorded[run.round.id] = run.round
        log.info("round %d %s%s", run.round.id, state.value, f" ({reason})" if reason else "")
        return state is RoundState.COMPLETE

    async def _solve(self, run: _Run) -> tuple[RoundState, str | None]:
        samples = await self._store.call(lambda store: list(store.iter_samples(run.round.id)))
        try:
            positions = await self._tracker.solve(run.round.id, samples)
        except SnapdError as err:
            log.warning("round %d: the batch solve failed: %s", run.round.id, err)
            return RoundState.FAILED, SOLVE_FAILED
        except (ArithmeticError, ValueError) as err:
            # Numerical trouble in the estimator (numpy's LinAlgError is a ValueError), e.g. from
            # a calibration that puts every distance at infinity: a bug to fix there, logged with
            # its traceback, but the round must end, not its task.
            log.error("round %d: the batch solve crashed: %r", run.round.id, err, exc_info=err)
            return RoundState.FAILED, SOLVE_FAILED
        await self._store.call(Store.save_positions, run.round.id, positions)
        self.publish_positions(positions)
        # The solve's warnings (e.g. data that contradict the calibration) reach the log too.
        for warning in positions.info.get("warnings", ()):
            log.warning("round %d: %s", run.round.id, warning)
        return RoundState.COMPLETE, None

    def publish_positions(self, positions: Positions) -> None:
        """Make these the API's positions and tell the event subscribers."""
        self.positions = positions
        self._hub.publish(Event("positions", positions))

    def _finish(self, run: _Run, state: RoundState, reason: str | None) -> None:
        run.round = replace(run.round, state=state, reason=reason, ended_at=datetime.now(UTC))
        previous, run.active = run.active, None
        self.rounds_by_outcome[state.value] += 1
        self._publish(run)
        self._last_failed = set(run.round.progress.failed_nodes)
        self.on_nodes_changed([*run.round.progress.failed_nodes, *([previous] if previous else [])])

    async def _persist(self, run: _Run) -> None:
        r = run.round
        run.round = await self._store.call(
            Store.update_round,
            r.id,
            state=r.state,
            reason=r.reason,
            progress=r.progress,
            tx_power=r.tx_power,
            started_at=r.started_at,
        )

    async def _flush(self, run: _Run) -> None:
        """Write the round's state and progress to the store, at most every flush_interval_s."""
        while True:
            await run.dirty.wait()
            run.dirty.clear()
            r = run.round
            try:
                await self._store.call(
                    Store.update_round, r.id, state=r.state, progress=r.progress, started_at=r.started_at
                )
            except StoreError as err:  # the round's own store failure ends it; progress waits
                log.warning("round %d: progress not recorded: %s", r.id, err)
            await asyncio.sleep(self._flush_interval_s)

    def _publish(self, run: _Run) -> None:
        self._hub.publish(Event("round", run.round))

    # -- the observer's two calls ----------------------------------------------------------------

    async def stored(self, run: _Run, active: int, samples: Sequence[Sample]) -> None:
        try:
            fresh = await self._store.call(Store.add_samples, run.round.id, active, samples)
        except StoreError as err:
            # Samples that cannot be committed must not be taken as kept: stop the round (the
            # rotation sends SET_PASSIVE) and fail it, naming the problem once.
            if run.store_error is None:
                log.error("round %d: samples cannot be stored, the round stops: %s", run.round.id, err)
                run.store_error = str(err)
                self._rotation.request_stop()
            return
        if fresh:
            self._tracker.feed(run.round.id, fresh, self.publish_positions)

    def progressed(self, run: _Run, phase: Phase, progress: RoundProgress) -> None:
        state, started = run.round.state, run.round.started_at
        if phase is Phase.ROTATING and state is RoundState.PENDING:
            state, started = RoundState.RUNNING, datetime.now(UTC)
        failed_before = set(run.round.progress.failed_nodes)
        run.round = replace(
            run.round, state=state, progress=progress, tx_power=self._rotation.tx_power, started_at=started
        )
        changed = [n for n in progress.failed_nodes if n not in failed_before]
        if progress.active != run.active:
            changed += [n for n in (run.active, progress.active) if n is not None]
        run.active = progress.active
        if changed:
            self.on_nodes_changed(changed)
        run.dirty.set()
        self._publish(run)


class _Observer:
    """The rotation's RoundObserver for one run."""

    def __init__(self, scheduler: RoundScheduler, run: _Run) -> None:
        self._scheduler = scheduler
        self._run = run

    async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
        await self._scheduler.stored(self._run, active, samples)

    def progress(self, number: int, phase: Phase, progress: RoundProgress) -> None:
        self._scheduler.progressed(self._run, phase, progress)
