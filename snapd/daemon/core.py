"""The composition root: ``Daemon`` owns every part and task, and implements ``service.Service``.

``start()`` opens the store (rounds cut off by a restart are marked failed there), starts the
embedded simulator for a ``sim://`` URL, the serial link and relay client, the discovery task and
the HTTP server; ``stop()`` undoes it in reverse, stopping a running round with SET_PASSIVE and
closing the database last. One RSSI sample's path: link -> relay -> rotation -> scheduler (store
commit, then tracker) -> positions on the API.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

from aiohttp import web

from snapd import __version__
from snapd.config import LOCATE_SETTINGS, Settings, resolve_state_dir, split_listen
from snapd.daemon.events import EventHub
from snapd.daemon.inputs import (
    Sources,
    anchors_problem,
    estimator_inputs,
    fallback_calibration,
    rotation_settings,
    serial_url,
)
from snapd.daemon.metrics import DaemonCollector, DaemonParts
from snapd.daemon.scheduler import RoundScheduler
from snapd.daemon.worker import Tracker
from snapd.domain import (
    ROUNDS_PAGE_MAX,
    Anchor,
    CalibrationOrigin,
    CalibrationSource,
    Conflict,
    Event,
    EventStream,
    Health,
    InvalidRequest,
    LinkStatus,
    MeasurementsPage,
    NodeInfo,
    Positions,
    Round,
    RoundRequest,
    RoundsPage,
)
from snapd.errors import ConfigError, InputFileError, SnapdError, UsageError
from snapd.estimator import Calibration
from snapd.formats import calibration_problems, default_model_note, read_anchors_csv, read_calibration_toml
from snapd.rounds import DiscoveryTask, Rotation, node_info
from snapd.sim import EmbeddedSimulator, Scenario, resolve_scenario
from snapd.store import AsyncStore, Store
from snapd.wire import LinkEvent, LinkState, RelayClient, SerialForwarder, SerialLink

log = logging.getLogger(__name__)

DEMO_POLLS = 5
"""Polls per peer in the demo's rounds: short rounds, so that positions show within seconds."""
SIM_SCHEME = "sim://"


def _cursor(after: str | None) -> int | None:
    """A paging cursor this API issued (a row id: decimal, within SQLite's 64-bit integers)."""
    if after is None:
        return None
    if re.fullmatch(r"[0-9]{1,19}", after) is None or int(after) >= 2**63:
        raise InvalidRequest(f"after: {after[:40]!r} is not a cursor this API issued")
    return int(after)


class Daemon:
    """snapd's running state; see the module docstring. Implements ``snapd.http.service.Service``."""

    def __init__(
        self,
        settings: Settings,
        *,
        demo: bool = False,
        announce: Callable[[CalibrationOrigin | None], None] | None = None,
    ) -> None:
        """``demo``: start continuous rounds as soon as the link is up (``snapd run`` without a
        configuration or a serial port, so that positions show within seconds). ``announce``:
        called once at start, before anything else is logged, with the calibration in use (None
        when the start fails before it is known): the first log line."""
        self.settings = settings
        self._announce_once = announce
        self.demo = demo
        self._demo_task: asyncio.Task[None] | None = None
        self._demo_running = False
        """The demo's continuous series is what runs now (a user's round replaces it)."""
        self.url = serial_url(settings)
        self.hub = EventHub(replay=settings.http.sse_replay_events)
        self.sim: EmbeddedSimulator | None = None
        self._store: AsyncStore | None = None
        self._link: SerialLink | None = None
        self._relay: RelayClient | None = None
        self._rotation: Rotation | None = None
        self._tracker: Tracker | None = None
        self._scheduler: RoundScheduler | None = None
        self._discovery: DiscoveryTask | None = None
        self._forwarder: SerialForwarder | None = None
        self._http: web.AppRunner | None = None
        self._unhook_link: list[Callable[[], None]] = []
        self._started = time.monotonic()
        self.bound: tuple[str, int] | None = None
        self._time_scale = 1.0
        """The simulator's time scale (simulated seconds per wall second); 1 on a real network."""
        self.sources = Sources(CalibrationOrigin(), "none")
        self._scenario: Scenario | None = None
        """The simulated scenario (its calibration is the fallback), None on a real network."""

    # -- the parts (present between start and stop) ---------------------------------------------

    @property
    def store(self) -> AsyncStore:
        assert self._store is not None, "the daemon is not started"
        return self._store

    @property
    def link(self) -> SerialLink:
        assert self._link is not None, "the daemon is not started"
        return self._link

    @property
    def relay(self) -> RelayClient:
        assert self._relay is not None, "the daemon is not started"
        return self._relay

    @property
    def rotation(self) -> Rotation:
        assert self._rotation is not None, "the daemon is not started"
        return self._rotation

    @property
    def tracker(self) -> Tracker:
        assert self._tracker is not None, "the daemon is not started"
        return self._tracker

    @property
    def scheduler(self) -> RoundScheduler:
        assert self._scheduler is not None, "the daemon is not started"
        return self._scheduler

    # -- lifecycle -------------------------------------------------------------------------------

    async def start(self) -> None:
        """Bring every part up; raises SnapdError (a bad state dir, port, file) with a clear message."""
        s = self.settings
        state_dir = resolve_state_dir(s)
        try:
            self._store = await AsyncStore.open(state_dir, busy_timeout_s=s.store.busy_timeout_s)
            await self._start_parts()
        except BaseException:
            self._announce()  # what it was to run against, before the error that stopped it
            await self.stop()
            raise
        log.info(
            "state in %s; calibration: %s; anchors: %s",
            state_dir,
            self.sources.calibration,
            self.sources.anchors,
        )

    def _calibration_note(self) -> str | None:
        """The warning each round logs while the default model is in use (its scale is a guess)."""
        if self.sources.calibration.source is not CalibrationSource.DEFAULT:
            return None
        return default_model_note(
            "give one with --calibration FILE, [estimator] calibration, or snapd calibration set FILE"
        )

    def _announce(self, calibration: CalibrationOrigin | None = None) -> None:
        if self._announce_once is not None:
            announce, self._announce_once = self._announce_once, None
            announce(calibration)

    async def _start_parts(self) -> None:
        s = self.settings
        device = self.url
        time_scale = 1.0
        scenario: tuple[Scenario, int, float, int] | None = None
        if self.url.startswith(SIM_SCHEME):
            try:
                scenario = resolve_scenario(self.url, seed=None, time_scale=None, baudrate=None)
            except UsageError as err:  # an unknown scenario or a bad scenario file
                raise ConfigError(f"serial.url: {err}") from None
        self._scenario = scenario[0] if scenario else None
        calibration, anchors, self.sources = await estimator_inputs(
            self.settings.estimator, self.store, self._scenario
        )
        self._announce(self.sources.calibration)
        interrupted = self.store.store.interrupted
        if interrupted:
            log.warning("rounds cut off by a restart, marked failed: %s", interrupted)
        if scenario is not None:
            sc, seed, scale, baud = scenario
            self.sim = await EmbeddedSimulator.start(sc, seed=seed, time_scale=scale, baudrate=baud)
            device = self.sim.device_path
            time_scale = self.sim.core.clock.time_scale
        self._tracker = Tracker(calibration, anchors, s.estimator, origin=lambda: self.sources.calibration)
        self._link = SerialLink(
            device,
            ack_timeout_s=s.serial.ack_timeout_s,
            max_retries=s.serial.max_retries,
            reconnect_min_s=s.serial.reconnect_min_s,
            reconnect_max_s=s.serial.reconnect_max_s,
            baudrate=s.serial.baudrate,
        )
        self._relay = RelayClient(
            self._link,
            group=s.serial.group,
            answer_timeout_s=s.relay.answer_timeout_s,
            broadcast_window_s=s.relay.broadcast_window_s,
        )
        self._time_scale = time_scale
        self._rotation = Rotation(self._relay, self._link, rotation_settings(s, time_scale))
        lock = asyncio.Lock()
        self._scheduler = RoundScheduler(
            self.store, self._rotation, self._tracker, self._link, self.hub, s.round, discovery_lock=lock
        )
        self._scheduler.on_nodes_changed = self._nodes_changed
        self._scheduler.calibration_note = self._calibration_note
        latest = await self.store.call(Store.latest_positions)
        if latest is not None:
            self._scheduler.positions = latest
        self._unhook_link = [self._link.on_state(self._on_link)]
        await self._relay.start()
        await self._link.start()
        if s.serial.sf_listen:
            await self._start_forwarder(s.serial.sf_listen)
        self._discovery = DiscoveryTask(
            self._rotation, self._link, s.discovery, lock=lock, on_nodes=self._persist_nodes
        )
        self._discovery.start()
        await self._start_http()
        self._tracker.warm_up()  # after the API answers: the worker's imports compete for the CPU
        if self.demo:
            self._demo_task = asyncio.get_running_loop().create_task(self._demo(), name="demo rounds")

    async def _demo(self) -> None:
        await self.link.wait_up()
        try:
            started = await self.scheduler.start_round(RoundRequest(polls=DEMO_POLLS, continuous=True))
        except SnapdError as err:
            log.warning("demo: no rounds started: %s", err)
            return
        self._demo_running = True
        log.info(
            "demo: continuous rounds from round %d (POST /api/v1/rounds/%d/stop stops them;"
            " a POST /api/v1/rounds replaces them)",
            started.id,
            started.id,
        )

    async def _start_forwarder(self, listen: str) -> None:
        host, port = split_listen(listen)
        self._forwarder = SerialForwarder(self.link, host, port, mtu=self.link.mtu)
        try:
            await self._forwarder.start()
        except OSError as err:
            raise ConfigError(f"serial.sf_listen: cannot listen on {listen}: {err.strerror or err}") from None

    @property
    def forwarder(self) -> SerialForwarder | None:
        """The SerialForwarder server (``serial.sf_listen``), if one runs."""
        return self._forwarder

    async def _start_http(self) -> None:
        from snapd.http import make_app  # the edge: imported only where the server starts

        http = self.settings.http
        runner = web.AppRunner(make_app(self, self.settings), access_log=None, handle_signals=False)
        await runner.setup()
        self._http = runner
        site = web.TCPSite(runner, http.host, http.port, reuse_address=True)
        try:
            await site.start()
        except OSError as err:
            raise ConfigError(f"http.listen: cannot listen on {http.listen}: {err.strerror or err}") from None
        addresses = runner.addresses
        self.bound = (str(addresses[0][0]), int(addresses[0][1])) if addresses else (http.host, http.port)
        log.info("HTTP API on http://%s:%d/", *self.bound)

    async def stop(self) -> None:
        """Stop everything that was started, in reverse order; the database is closed last."""
        if self._demo_task is not None:
            self._demo_task.cancel()
            with contextlib.suppress(asyncio.CancelledError, SnapdError):
                await self._demo_task
            self._demo_task = None
        if self._http is not None:
            await self._http.cleanup()
            self._http = None
        if self._scheduler is not None:
            await self._scheduler.close()
        if self._discovery is not None:
            await self._discovery.stop()
        if self._forwarder is not None:
            await self._forwarder.stop()
            self._forwarder = None
        for unhook in self._unhook_link:
            unhook()
        self._unhook_link = []
        if self._relay is not None:
            await self._relay.stop()
        if self._link is not None:
            await self._link.stop()
        if self.sim is not None:
            await self.sim.close()
            self.sim = None
        if self._tracker is not None:
            await self._tracker.close()
        if self._store is not None:
            await self._store.close()
            self._store = None

    def alive(self) -> bool:
        """Every task the daemon owns is still running (the watchdog's condition)."""
        parts = [
            self._link is not None and self._link.running,
            self._discovery is not None and self._discovery.alive,
            self._scheduler is not None and self._scheduler.alive,
        ]
        return all(parts)

    def status_line(self) -> str:
        """systemd's STATUS=: the link, the sensors, the round."""
        link = self._link.state.name.lower() if self._link is not None else "starting"
        nodes = len(self._rotation.nodes) if self._rotation is not None else 0
        current = self._scheduler.current if self._scheduler is not None else None
        running = f"round {current.id} {current.state.value}" if current is not None else "idle"
        return f"link {link}, {nodes} sensors, {running}"

    def reload(self, settings: Settings) -> None:
        """SIGHUP: the round, discovery and estimator settings take effect from the next round;
        the calibration and anchors files named are read again. Raises SnapdError (a bad file)
        before anything changes."""
        est = settings.estimator
        calibration = read_calibration_toml(est.calibration) if est.calibration else None
        anchors = read_anchors_csv(est.anchors) if est.anchors else None
        old, self.settings = self.settings, settings
        if self._rotation is not None:
            self._rotation.settings = rotation_settings(settings, self._time_scale)
        if self._scheduler is not None:
            self._scheduler.settings = settings.round
        if self._discovery is not None:
            self._discovery.settings = settings.discovery
        if self._tracker is not None:
            self._tracker.settings = est
            self._tracker.use(calibration=calibration, anchors=anchors)
            if calibration is not None:
                origin = CalibrationOrigin(CalibrationSource.HANDED, est.calibration)
                self.sources = replace(self.sources, calibration=origin)
        changed = {
            k: v
            for k, v in est.model_dump().items()
            if getattr(old.estimator, k) != v and k in LOCATE_SETTINGS
        }
        if changed:
            log.info(
                "estimator settings from the next round: %s",
                ", ".join(f"{k} = {v!r}" for k, v in changed.items()),
            )
        for section in ("serial", "http", "store"):
            if getattr(old, section) != getattr(settings, section):
                log.warning("[%s] changed: it takes effect at the next start, not on reload", section)

    # -- callbacks from the parts ----------------------------------------------------------------

    def _on_link(self, event: LinkEvent) -> None:
        up = event.state is LinkState.UP
        log.log(logging.INFO if up else logging.WARNING, "link %s (%s)", "up" if up else "down", event.reason)
        self.hub.publish(Event("link", LinkStatus(state="up" if up else "down", reason=event.reason)))

    def _on_nodes(self, nodes: Sequence[NodeInfo]) -> None:
        for node in nodes:
            self.hub.publish(Event("node", node))

    async def _persist_nodes(self, nodes: Sequence[NodeInfo]) -> None:
        for node in nodes:
            await self.store.call(Store.upsert_node, node)
        self._on_nodes(nodes)

    # -- Service ---------------------------------------------------------------------------------

    async def health(self) -> Health:
        up = self._link is not None and self._link.state is LinkState.UP
        current = self._scheduler.current if self._scheduler is not None else None
        return Health(
            status="ok",
            link="up" if up else "down",
            serial=self.url,
            round=current.id if current is not None else None,
            nodes=len(self._rotation.nodes) if self._rotation is not None else 0,
            uptime_s=time.monotonic() - self._started,
            version=__version__,
            calibration=self.sources.calibration,
            link_reason=None if up else (self._link.reason if self._link is not None else "starting"),
        )

    async def nodes(self) -> Sequence[NodeInfo]:
        live = {n.id: n for n in self.node_infos()}
        stored = {n.id: n for n in await self.store.call(Store.nodes)}
        return [live.get(i) or stored[i] for i in sorted(set(live) | set(stored))]

    def node_infos(self) -> list[NodeInfo]:
        """The sensors the rotation knows, with their state in the round (if one runs)."""
        return [
            node_info(known, state=self.scheduler.node_state(known.id))
            for known in sorted(self.rotation.nodes.values(), key=lambda k: k.id)
        ]

    def _nodes_changed(self, ids: Sequence[int]) -> None:
        for node in sorted(set(ids)):
            known = self.rotation.nodes.get(node)
            if known is not None:
                self.hub.publish(Event("node", node_info(known, state=self.scheduler.node_state(node))))

    async def positions(self) -> Positions:
        return self.scheduler.positions

    async def start_round(self, request: RoundRequest) -> Round:
        current = self.scheduler.current
        # Any request of the user's ends the demo, whether or not its round is still running (a
        # flag left set would let the user's next request stop the user's own round).
        demo, self._demo_running = self._demo_running, False
        if demo and current is not None and not current.state.final:
            # The demo's rounds only keep the map alive until someone asks for a round: the
            # user's request takes over instead of meeting a 409 from a series nobody started.
            log.info("demo: round %d stopped for the requested round", current.id)
            await self.scheduler.stop_round(current.id)
        return await self.scheduler.start_round(request)

    async def stop_round(self, round_id: int) -> Round:
        self._demo_running = False  # the user took over: a later request must not stop theirs
        return await self.scheduler.stop_round(round_id)

    async def list_rounds(self, after: str | None, limit: int) -> RoundsPage:
        before = _cursor(after)
        if not 1 <= limit <= ROUNDS_PAGE_MAX:
            raise InvalidRequest(f"limit must be in 1..{ROUNDS_PAGE_MAX}, not {limit}")
        rounds, cursor, total = await self.scheduler.list_rounds(before, limit)
        return RoundsPage(rounds=rounds, total=total, next=None if cursor is None else str(cursor))

    async def get_round(self, round_id: int) -> Round:
        return await self.scheduler.get_round(round_id)

    async def round_positions(self, round_id: int) -> Positions:
        found = await self.store.call(Store.get_positions, round_id, "final")
        if found is not None:
            return found
        known = await self.scheduler.get_round(round_id)  # UnknownRound if there is none
        raise Conflict(f"round {round_id} is {known.state.value} and has no final positions")

    async def measurements(self, round_id: int, after: str | None, limit: int) -> MeasurementsPage:
        await self.scheduler.get_round(round_id)
        cursor = _cursor(after)
        if not 1 <= limit <= 10_000:
            raise InvalidRequest(f"limit must be in 1..10000, not {limit}")
        samples, next_cursor = await self.store.call(Store.samples_page, round_id, cursor, limit)
        total = await self.store.call(Store.count_samples, round_id)
        return MeasurementsPage(
            round=round_id,
            total=total,
            samples=samples,
            next=str(next_cursor) if next_cursor is not None else None,
        )

    async def get_calibration(self) -> Calibration:
        return self.tracker.calibration

    async def put_calibration(self, calibration: Calibration) -> Calibration:
        problems = calibration_problems(calibration)
        if problems:
            raise InvalidRequest("; ".join(f"{field}: {problem}" for field, problem in problems))
        await self.store.call(Store.set_calibration, calibration)
        self.tracker.use(calibration=calibration)
        self.sources = replace(self.sources, calibration=CalibrationOrigin(CalibrationSource.STORED))
        log.info(
            "calibration replaced over the API (a=%g, c=%g, sigma=%g)",
            calibration.a,
            calibration.c,
            calibration.sigma_db,
        )
        return calibration

    async def reset_calibration(self) -> Calibration:
        try:
            calibration, origin = fallback_calibration(self.settings.estimator, self._scenario)
        except InputFileError as err:  # the file handed over was edited into something unusable
            raise Conflict(f"cannot go back to the calibration handed over: {err}") from None
        await self.store.call(Store.clear_calibration)
        self.tracker.use(calibration=calibration)
        self.sources = replace(self.sources, calibration=origin)
        log.info("calibration reset over the API: back to %s", origin)
        return calibration

    async def get_anchors(self) -> Sequence[Anchor]:
        return [Anchor(i, x, y) for i, (x, y) in sorted(self.tracker.anchors.items())]

    async def reset_anchors(self) -> Sequence[Anchor]:
        await self.store.call(Store.set_anchors, [])
        self.tracker.use(anchors={})
        log.info("anchors reset over the API: none (relative frame)")
        return []

    async def put_anchors(self, anchors: Sequence[Anchor]) -> Sequence[Anchor]:
        problem = anchors_problem(anchors)
        if problem is not None:
            raise InvalidRequest(f"anchors: {problem}")
        await self.store.call(Store.set_anchors, list(anchors))
        self.tracker.use(anchors={a.id: (a.x, a.y) for a in anchors})
        log.info("anchors replaced over the API: %d", len(anchors))
        return await self.get_anchors()

    async def truth(self) -> Sequence[Anchor] | None:
        if self.sim is None:
            return None
        return [Anchor(i, x, y) for i, (x, y) in sorted(self.sim.truth().items())]

    def subscribe_events(
        self, last_event_id: str | None = None
    ) -> contextlib.AbstractAsyncContextManager[EventStream]:
        return self.hub.subscribe(last_event_id)

    def collector(self) -> DaemonCollector:
        return DaemonCollector(
            lambda: DaemonParts(
                hub=self.hub,
                link=self._link,
                relay=self._relay,
                rotation=self._rotation,
                scheduler=self._scheduler,
                tracker=self._tracker,
                forwarder=self._forwarder,
            )
        )
