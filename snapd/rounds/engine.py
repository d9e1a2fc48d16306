"""One round (docs/protocol.md section 7): discovery, configuration, each sensor active in turn.

The engine talks to the network only through ``RelayOps`` (``snapd.wire.relay.RelayClient`` implements
it) and watches the link through ``LinkWatch`` (``snapd.wire.link.SerialLink``), so that its tests run
against the simulator over a real pty. It owns no task: its owner (the daemon) awaits
``Rotation.run_round`` and persists what the round produces through the ``RoundObserver`` it
passes in. Every deadline is a ``*_s`` field of ``RotationSettings``.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import replace
from typing import TypeVar

from snapd.domain import RoundState, Sample, SampleKey, sample_key
from snapd.rounds.plan import (
    FailReason,
    KnownNode,
    LinkWatch,
    Phase,
    RelayOps,
    RotationSettings,
    RoundObserver,
    RoundOutcome,
    RoundPlan,
    pass_wire_id,
    sweep_deadline_s,
    unwrap_seq,
    wire_round_id,
)
from snapd.rounds.tally import LINK_LOST, STOP, Mark, Sweep, Tally
from snapd.wire import (
    CHANNEL_LEASE_S,
    FW_VERSION,
    FW_VERSION_CHANNELS,
    AckStatus,
    ActiveDone,
    AnswerTimeout,
    Configure,
    LinkDown,
    LinkError,
    LinkEvent,
    LinkState,
    Message,
    NotAcknowledged,
    RssiReport,
    SetActive,
)

log = logging.getLogger(__name__)

T = TypeVar("T")


__all__ = [
    "FailReason",
    "KnownNode",
    "LinkWatch",
    "Phase",
    "RelayOps",
    "Rotation",
    "RotationSettings",
    "RoundObserver",
    "RoundOutcome",
    "RoundPlan",
    "sweep_deadline_s",
    "unwrap_seq",
    "wire_round_id",
]

_OUTCOME_COUNTER = {
    RoundState.COMPLETE: "rounds_swept",
    RoundState.STOPPED: "rounds_stopped",
    RoundState.FAILED: "rounds_failed",
}
_COUNTERS = (
    "rounds_started",
    "rounds_swept",
    "rounds_stopped",
    "rounds_failed",
    "samples",
    "reports",
    "reports_lost",
    "duplicate_exchanges",
    "set_active_resends",
    "busy_answers",
    "node_failures",
    "stray_messages",
    "link_waits",
)


class _Stopped(Exception):
    """The round was asked to stop."""


class _RoundFailed(Exception):
    def __init__(self, reason: FailReason, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason
        self.detail = detail


class Rotation:
    """Runs rounds over a relay, one at a time, on one event loop."""

    def __init__(
        self,
        relay: RelayOps,
        link: LinkWatch,
        settings: RotationSettings | None = None,
        *,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self._relay = relay
        self._link = link
        self.settings = settings or RotationSettings()
        self._clock = clock
        self.nodes: dict[int, KnownNode] = {}
        self.tx_powers: dict[int, int] = {}
        """The power the last CONFIGURE set per sensor (recorded with its samples)."""
        self._stop = asyncio.Event()
        self._number = 0
        self._round_id = 0
        self._sweep: Sweep | None = None
        self._seen: set[SampleKey | None] = set()
        self._channel: int | None = None
        """The channel of the pass under way (its samples' label; None: not known)."""
        self._away: int | None = None
        """The channel the network was sent to, away from home (None: at home)."""
        self._away_order: list[int] = []
        self._tuned_at = 0.0
        self.counters: dict[str, int] = dict.fromkeys(_COUNTERS, 0)
        """Totals since start, for /metrics."""

    # -- discovery -------------------------------------------------------------------------------

    async def discover(self) -> dict[int, KnownNode]:
        """DISCOVER and collect ANNOUNCEs; a sensor of a version other than 1 or 2 (with its home
        channel) is listed, not eligible."""
        s = self.settings
        announces = await self._relay.discover(window_s=s.discover_window_s, backoff_ms=s.discover_backoff_ms)
        now = self._clock()
        for src, ann in sorted(announces.items()):
            known = KnownNode(id=src, announce=ann, last_seen=now)
            if not known.eligible:
                log.warning(
                    "sensor %d announces protocol version %d, not %d or %d with a home channel:"
                    " listed, left out of rounds",
                    src,
                    ann.fw_version,
                    FW_VERSION,
                    FW_VERSION_CHANNELS,
                )
            self.nodes[src] = known
        log.info("discovered %d sensors: %s", len(announces), sorted(announces))
        return dict(self.nodes)

    # -- a round ---------------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Stop the running round: it sends SET_PASSIVE and ends ``stopped`` (no effect on a
        round that has not begun: its owner must not start it)."""
        self._stop.set()
        if self._sweep is not None:  # the sweep's wait ends at once, between two samples
            self._sweep.inbox.put_nowait(STOP)

    async def run_round(self, number: int, plan: RoundPlan, observer: RoundObserver) -> RoundOutcome:
        """Round ``number`` (the persistent counter), from discovery to the last ACTIVE_DONE.

        Network trouble never raises: the outcome is ``COMPLETE`` (swept), ``STOPPED`` or
        ``FAILED`` with its reason. On cancellation a best-effort SET_PASSIVE is sent, then CancelledError goes on.
        """
        self._stop.clear()  # a stop asked while no round ran is not for this one
        self._number = number
        self._round_id = wire_round_id(number)
        self._channel = None
        self._seen = set()
        tally = Tally(number, observer, self.counters)
        self.counters["rounds_started"] += 1
        unsubscribe = self._relay.subscribe(self._on_message)
        unwatch = self._link.on_state(self._on_link)
        state, reason, detail = RoundState.COMPLETE, None, None
        try:
            await self._rotate(plan, tally)
        except _Stopped:
            state, reason, detail = RoundState.STOPPED, "stopped", "stopped on request"
            await self._abort()
            await self._return_home()
        except _RoundFailed as err:
            state, reason, detail = RoundState.FAILED, str(err.reason), err.detail
            log.warning("round %d failed: %s", number, err.detail)
            await self._abort()
            await self._return_home()
        except LinkError as err:  # a path that does not expect link trouble: still not a crash
            state, reason, detail = RoundState.FAILED, str(FailReason.LINK_LOST), str(err)
            log.warning("round %d failed: %s", number, err)
            await self._abort()
            await self._return_home()
        except asyncio.CancelledError:
            await asyncio.shield(self._abort())
            await asyncio.shield(self._return_home())
            raise
        else:
            await self._return_home()
        finally:
            unsubscribe()
            unwatch()
            self._sweep = None
        self.counters[_OUTCOME_COUNTER[state]] += 1
        tally.phase, tally.active = Phase.ENDED, None
        return RoundOutcome(state=state, reason=reason, detail=detail, progress=tally.publish())

    async def _rotate(self, plan: RoundPlan, tally: Tally) -> None:
        self._check_stop()
        if plan.rediscover or not any(n.eligible for n in self.nodes.values()):
            tally.phase = Phase.DISCOVERING
            tally.publish()
            await self._guarded(self.discover)
        order = sorted(n.id for n in self.nodes.values() if n.eligible)
        if len(order) < 3:
            raise _RoundFailed(
                FailReason.TOO_FEW_SENSORS, f"fewer than three sensors answered discovery ({len(order)})"
            )
        home = self.home_channel
        if plan.channels and home is None:
            raise _RoundFailed(
                FailReason.TOO_FEW_SENSORS,
                f"channels {list(plan.channels)} need sensors of protocol version 2:"
                f" none of the {len(order)} announced a home channel",
            )
        passes: list[int | None] = list(plan.channels) if plan.channels else [home]
        first_wire = plan.wire_id if plan.wire_id is not None else wire_round_id(self._number)
        orders = [order if channel == home else self._movable(order) for channel in passes]
        tally.phase, tally.total_nodes = Phase.CONFIGURING, sum(len(o) for o in orders)
        tally.publish()
        asked: set[int] = set()
        answered: set[int] = set()
        for k, (channel, pass_order) in enumerate(zip(passes, orders, strict=True)):
            self._round_id = pass_wire_id(first_wire, k)
            self._channel = channel
            tally.channel = channel
            if k > 0:
                tally.phase = Phase.ROTATING  # a round under way stays running between passes
            tally.publish()
            away = channel is not None and channel != home
            if away and not self._relay_moves():
                log.warning("channel %d skipped: the relay does not speak protocol version 2", channel)
                ready: set[int] = set()
            elif away:
                assert channel is not None
                ready = await self._guarded(lambda c=channel, o=pass_order: self._tune(c, o))  # type: ignore[misc]
            else:
                await self._guarded(self._go_home)
                await self._guarded(lambda: self._configure(order))
                ready = set(pass_order)
            await self._pass(plan, pass_order, ready, tally, asked, answered)
        self._sweep = None
        if len(answered) < 3:
            raise _RoundFailed(
                FailReason.TOO_FEW_SENSORS,
                f"fewer than three sensors answered ({len(answered)} of {len(order)})",
            )

    async def _pass(
        self,
        plan: RoundPlan,
        pass_order: Sequence[int],
        ready: set[int],
        tally: Tally,
        asked: set[int],
        answered: set[int],
    ) -> None:
        """Every sensor of one channel's pass active once; a sensor that did not take the
        channel (``ready``) or does not answer is noted silent on it."""
        tally.phase = Phase.ROTATING
        channel = self._channel
        active = [n for n in pass_order if n in ready]
        if active:
            first, last = active[0], active[-1]
            command = SetActive(
                round=self._round_id, polls=plan.polls, first=first, last=last, give_up=plan.give_up
            )
            deadline_s = sweep_deadline_s(plan.polls, last - first, self.settings)
        for node in pass_order:
            asked.add(node)
            ok = False
            if node in ready:
                if self._away is not None and self._lease_due(deadline_s):
                    await self._guarded(lambda: self._tune(self._away or 0, pass_order))
                sweep = Sweep(node)
                self._sweep = sweep
                tally.active, tally.sweep = node, sweep
                tally.publish()
                ok = await self._turn(command, deadline_s, sweep, tally)
            if ok:
                answered.add(node)
            elif channel is not None:
                tally.silent.setdefault(channel, []).append(node)
            tally.failed_nodes[:] = sorted(asked - answered)
            tally.end_sweep()
            tally.publish()

    # -- channels (docs/protocol.md section 10) --------------------------------------------------

    @property
    def home_channel(self) -> int | None:
        """The home channel the version 2 sensors announce (the relay's first), if any."""
        homes = [n.home_channel for n in sorted(self.nodes.values(), key=lambda n: not n.announce.is_relay)]
        known = [h for h in homes if h is not None]
        return known[0] if known else None

    def _movable(self, order: Sequence[int]) -> list[int]:
        """The sensors that may be sent another channel: version 2 only."""
        return [n for n in order if self.nodes[n].channels]

    def _relay_node(self) -> int | None:
        return next((n.id for n in self.nodes.values() if n.eligible and n.announce.is_relay), None)

    def _relay_moves(self) -> bool:
        relay = self._relay_node()
        return relay is not None and self.nodes[relay].channels

    def _lease_due(self, deadline_s: float) -> bool:
        """Half a lease gone (in the sensors' time) by the end of the next sweep: renew it."""
        loop = asyncio.get_running_loop()
        lease_s = CHANNEL_LEASE_S * self.settings.sweep_time_scale
        return loop.time() + deadline_s - self._tuned_at > lease_s / 2

    def _channel_command(self, power: int, channel: int) -> Configure:
        s = self.settings
        return Configure(
            tx_power=power,
            channel=channel,
            poll_interval_ms=s.poll_interval_ms,
            reply_timeout_ms=s.reply_timeout_ms,
        )

    async def _tune(self, channel: int, pass_order: Sequence[int]) -> set[int]:
        """CONFIGURE(channel) to the version 2 sensors (10.2): one broadcast when every known
        sensor speaks version 2 and they share a power, else one per sensor, the relay's last.
        Those whose ACK is missing are asked again once the relay has moved. The sensors that
        acknowledged."""
        s = self.settings
        nodes = list(pass_order)
        powers = {n: s.tx_power or self.nodes[n].announce.tx_power for n in nodes}
        every_v2 = all(n.channels for n in self.nodes.values() if n.eligible)
        relay = self._relay_node()
        acks: dict[int, AckStatus] = {}
        if every_v2 and len(set(powers.values())) == 1:
            acks = await self._relay.configure(
                self._channel_command(powers[nodes[0]], channel),
                window_s=s.configure_window_s,
                expected=nodes,
            )
        else:
            for node in [n for n in nodes if n != relay] + [n for n in nodes if n == relay]:
                with contextlib.suppress(AnswerTimeout, NotAcknowledged):
                    acks.update(
                        await self._relay.configure(
                            self._channel_command(powers[node], channel), dest=node, window_s=s.ack_timeout_s
                        )
                    )
        self._away, self._away_order = channel, nodes
        self._tuned_at = asyncio.get_running_loop().time()
        for node in [n for n in nodes if acks.get(n) != AckStatus.OK]:  # on the new channel now
            with contextlib.suppress(AnswerTimeout, NotAcknowledged):
                acks.update(
                    await self._relay.configure(
                        self._channel_command(powers[node], channel), dest=node, window_s=s.ack_timeout_s
                    )
                )
        ready = {n for n in nodes if acks.get(n) == AckStatus.OK}
        if nodes and relay in nodes and relay not in ready:
            log.warning("the relay did not take channel %d: no sensor is measured on it", channel)
            ready = set()
        missing = sorted(set(nodes) - ready)
        if missing:
            log.info("channel %d: sensors %s did not acknowledge it", channel, missing)
        self.tx_powers.update(powers)
        return ready

    async def _go_home(self) -> None:
        """Back to the home channel (10.2 step 4), if a pass took the network away."""
        home, away = self.home_channel, self._away
        if away is None or home is None:
            return
        s = self.settings
        nodes = self._movable(self._eligible())
        powers = {n: s.tx_power or self.nodes[n].announce.tx_power for n in nodes}
        relay = self._relay_node()
        self._away = None
        if len(set(powers.values())) == 1:
            await self._relay.configure(
                self._channel_command(powers[nodes[0]], home), window_s=s.configure_window_s, expected=nodes
            )
            return
        for node in [n for n in nodes if n != relay] + [n for n in nodes if n == relay]:
            with contextlib.suppress(AnswerTimeout, NotAcknowledged):
                await self._relay.configure(
                    self._channel_command(powers[node], home), dest=node, window_s=s.ack_timeout_s
                )

    async def _return_home(self) -> None:
        """Best effort at the end of any round: a sensor that misses it comes home by itself."""
        try:
            await self._go_home()
        except (AnswerTimeout, LinkError) as err:
            log.info("CONFIGURE(home) after the round: %s", err)

    async def _configure(self, order: Sequence[int]) -> None:
        """CONFIGURE every sensor: one broadcast when they share a power, else one per sensor."""
        s = self.settings
        powers = {n: s.tx_power or self.nodes[n].announce.tx_power for n in order}

        def command(power: int) -> Configure:
            return Configure(
                tx_power=power,
                channel=s.channel,
                poll_interval_ms=s.poll_interval_ms,
                reply_timeout_ms=s.reply_timeout_ms,
            )

        acks: dict[int, AckStatus] = {}
        if len(set(powers.values())) == 1:
            # the window closes as soon as every sensor has answered
            acks = await self._relay.configure(
                command(powers[order[0]]), window_s=s.configure_window_s, expected=order
            )
        for node in [n for n in order if n not in acks]:  # ACKs to a broadcast can collide
            try:
                acks.update(
                    await self._relay.configure(command(powers[node]), dest=node, window_s=s.ack_timeout_s)
                )
            except (AnswerTimeout, NotAcknowledged):
                log.warning("sensor %d did not acknowledge CONFIGURE", node)
        for node, status in sorted(acks.items()):
            if status != AckStatus.OK:
                log.warning("sensor %d answered CONFIGURE with %s", node, AckStatus(status).name)
        self.tx_powers = powers

    @property
    def tx_power(self) -> int | None:
        """The power the last CONFIGURE set, if the sensors share one."""
        values = set(self.tx_powers.values())
        return values.pop() if len(values) == 1 else None

    async def _turn(self, command: SetActive, deadline_s: float, sweep: Sweep, tally: Tally) -> bool:
        """One node's sweep: True once its ACTIVE_DONE arrived, False if it failed this round.

        A lost link is waited for (``link_wait_s``) and then the identical SET_ACTIVE is sent
        again without counting as a retry: the relay's SET_PASSIVE(0) on link-up ended the sweep.
        """
        s = self.settings
        node = sweep.node
        attempts = busy = 0
        while True:
            try:
                status = await self._interruptible(self._set_active(node, command))
                if status == AckStatus.OK and await self._consume(sweep, tally, deadline_s):
                    return True
            except LinkDown:
                await self._wait_link()
                # Whatever ran on the air while the relay was away is ended first (docs/protocol.md
                # 4.0); the relay client does the same on link-up, and both precede the resend.
                await self._guarded(self._abort_all)
                away = self._away
                if away is not None:  # SET_PASSIVE(0) sent the version 2 sensors home (10.1)
                    await self._guarded(lambda c=away: self._tune(c, self._away_order))  # type: ignore[misc]
                sweep.forget_link_loss()
                self.counters["set_active_resends"] += 1
                continue
            if status == AckStatus.BUSY and busy < s.max_busy_retries:
                busy += 1
                self.counters["busy_answers"] += 1
                log.info("sensor %d is busy in another round: SET_PASSIVE(0), then SET_ACTIVE", node)
                await self._passive_quietly(0, node)
                continue
            if status == AckStatus.OK:
                log.info("sensor %d: no ACTIVE_DONE within %.1f s", node, deadline_s)
            elif status is None:
                log.info("sensor %d did not acknowledge SET_ACTIVE", node)
            else:
                log.warning("sensor %d answered SET_ACTIVE with %s", node, AckStatus(status).name)
                attempts = s.max_retries  # bad arguments or unknown round: a resend cannot help
            attempts += 1
            if attempts > s.max_retries:
                log.warning("sensor %d failed this round", node)
                self.counters["node_failures"] += 1
                await self._passive_quietly(self._round_id, node)
                return False
            self.counters["set_active_resends"] += 1

    async def _set_active(self, node: int, command: SetActive) -> AckStatus | None:
        try:
            return await self._relay.set_active(node, command, timeout_s=self.settings.ack_timeout_s)
        except (AnswerTimeout, NotAcknowledged):
            return None

    async def _consume(self, sweep: Sweep, tally: Tally, deadline_s: float) -> bool:
        """Hand this sweep's new samples on as they come, until ACTIVE_DONE (True) or the deadline."""
        loop = asyncio.get_running_loop()
        end = loop.time() + deadline_s
        while sweep.done is None:
            self._check_stop()
            remaining = end - loop.time()
            if remaining <= 0:
                return False
            try:
                async with asyncio.timeout(remaining):
                    message = await sweep.inbox.get()
            except TimeoutError:
                return False
            if message is STOP:
                raise _Stopped
            if isinstance(message, Mark):
                raise LinkDown("the link went down during the sweep")
            if isinstance(message, ActiveDone):
                sweep.done = message
                if message.reports > sweep.highest_report + 1:
                    sweep.highest_report = message.reports - 1
            else:
                new = self._accept(sweep, message, tally)
                self.counters["reports"] += 1
                if new:
                    tally.samples += len(new)
                    self.counters["samples"] += len(new)
                    await tally.observer.samples(tally.number, sweep.node, new)
            tally.publish()
        return True

    def _accept(self, sweep: Sweep, report: RssiReport, tally: Tally) -> list[Sample]:
        """The samples of a report that were never seen (``domain.sample_key``: an exchange's two
        samples share its round, active sensor and seq)."""
        active = sweep.node
        samples: list[Sample] = []
        now = self._clock()
        for ex in report.exchanges:
            pair = self._samples_of(active, ex.peer, ex.seq, ex.rssi_at_active, ex.rssi_at_peer, now)
            keys = {sample_key(s) for s in pair}
            if keys <= self._seen:
                self.counters["duplicate_exchanges"] += 1
                continue
            self._seen |= keys
            samples.extend(pair)
        if samples:  # a report all of whose exchanges were seen is a repeat, not a new report
            sweep.received_reports += 1
            sweep.highest_report = max(
                sweep.highest_report, unwrap_seq(sweep.highest_report, report.report_seq)
            )
        return samples

    def _samples_of(
        self, active: int, peer: int, seq: int, rssi_at_active: int, rssi_at_peer: int, now: float
    ) -> list[Sample]:
        """Both directions of one exchange, in the unit the measuring node announced."""
        out = []
        for tx, rx, rssi in ((peer, active, rssi_at_active), (active, peer, rssi_at_peer)):
            known = self.nodes.get(rx)
            out.append(
                Sample(
                    tx=tx,
                    rx=rx,
                    rssi=float(rssi),
                    kind=known.rssi_kind if known else "dbm",
                    round=self._number,
                    seq=seq,
                    t=now,
                    battery_mv=known.announce.battery_mv if known else None,
                    tx_power=self.tx_powers.get(tx),
                    active=active,
                    channel=self._channel,
                )
            )
        return out

    # -- plumbing --------------------------------------------------------------------------------

    def _on_message(self, src: int, message: Message) -> None:
        """Relay callback (on the link's reader task): route this round's reports to the sweep."""
        sweep = self._sweep
        if not isinstance(message, RssiReport | ActiveDone):
            return
        known = self.nodes.get(src)
        if known is not None:  # heard from: ``last_seen`` on the API
            self.nodes[src] = replace(known, last_seen=self._clock())
        if sweep is None or src != sweep.node or message.round != self._round_id:
            self.counters["stray_messages"] += 1
            log.debug("ignored %s from %d (round %d)", type(message).__name__, src, message.round)
            return
        sweep.inbox.put_nowait(message)

    def _on_link(self, event: LinkEvent) -> None:
        """Link callback: a link that goes down interrupts the sweep being waited for."""
        if event.state == LinkState.DOWN and self._sweep is not None:
            self._sweep.inbox.put_nowait(LINK_LOST)

    def _check_stop(self) -> None:
        if self._stop.is_set():
            raise _Stopped

    async def _interruptible(self, aw: Awaitable[T]) -> T:
        """``await aw`` unless a stop is requested first (then _Stopped, with aw cancelled)."""
        if self._stop.is_set():
            if inspect.iscoroutine(aw):
                aw.close()  # never started: close it rather than leave it un-awaited
            raise _Stopped
        task = asyncio.ensure_future(aw)
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for fut in (task, stop):
                if not fut.done():
                    fut.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await fut
        if task.cancelled():
            raise _Stopped
        return task.result()

    async def _guarded(self, fn: Callable[[], Awaitable[T]]) -> T:
        """``await fn()``, interruptible by a stop; on a lost link, wait for it and call again.

        A relay that does not acknowledge serial frames (NotAcknowledged: the link already
        resent each one) gets ``max_retries`` more chances, then the round fails ``link_lost``.
        """
        unacknowledged = 0
        while True:
            try:
                return await self._interruptible(fn())
            except LinkDown:
                await self._wait_link()
            except NotAcknowledged as err:
                unacknowledged += 1
                if unacknowledged > self.settings.max_retries:
                    raise _RoundFailed(
                        FailReason.LINK_LOST, f"the relay stopped acknowledging: {err}"
                    ) from None

    async def _wait_link(self) -> None:
        """Wait up to ``link_wait_s`` for the link to come back, else fail the round (link_lost)."""
        wait_s = self.settings.link_wait_s
        log.warning("link lost during round %d: waiting up to %.1f s for it", self._number, wait_s)
        self.counters["link_waits"] += 1
        try:
            await self._interruptible(self._link.wait_up(wait_s))
        except TimeoutError:
            raise _RoundFailed(
                FailReason.LINK_LOST, f"the link did not come back within {wait_s:g} s"
            ) from None
        log.info("link back: round %d goes on", self._number)

    async def _passive_quietly(self, round_id: int, node: int) -> None:
        try:
            await self._relay.set_passive(round_id, dest=node, timeout_s=self.settings.ack_timeout_s)
        except (AnswerTimeout, LinkError):
            log.info("sensor %d did not acknowledge SET_PASSIVE(%d)", node, round_id)

    def _eligible(self) -> list[int]:
        return [n.id for n in self.nodes.values() if n.eligible]

    async def _abort_all(self) -> None:
        with contextlib.suppress(AnswerTimeout, NotAcknowledged):
            await self._relay.set_passive(0, expected=self._eligible())

    async def _abort(self) -> None:
        """Best effort: every sensor passive for this round (a dead link cannot be helped)."""
        try:
            await self._relay.set_passive(self._round_id, expected=self._eligible())
        except (AnswerTimeout, LinkError) as err:
            log.info("SET_PASSIVE(%d) after the round: %s", self._round_id, err)
