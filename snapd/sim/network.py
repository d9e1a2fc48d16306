"""The emulated motes: the relay's forwarding and every sensor's handling of the ten commands.

docs/protocol.md sections 3 to 7. Frames between motes go over the ``Air``
(``air.py``); the relay hands frames for the SNAP to ``uplink`` (the serial side) and gets the
SNAP's packets from ``from_host``. All delays are simulated seconds on the ``Timeline``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
from collections import Counter
from collections.abc import Callable

import numpy as np

from snapd.sim.air import Air, Timeline
from snapd.sim.faults import Biased, Dead, Dies, RadioLoss
from snapd.sim.mote import Mote, Sweep
from snapd.sim.radio import BurstLoss, RadioChannel, pa_output_dbm
from snapd.sim.scenario import Scenario
from snapd.sim.sweep import LinkState, SweepArgs, SweepPlan, plan_sweep
from snapd.sim.timing import SimClock, airtime_s
from snapd.wire import BROADCAST, SNAP_ADDRESS, AmPacket
from snapd.wire import messages as m

log = logging.getLogger(__name__)

REPORT_AIRTIME_S = airtime_s(4 + 8 * m.MAX_EXCHANGES_PER_REPORT)
_ACKED = (m.AmType.CONFIGURE, m.AmType.SET_ACTIVE, m.AmType.SET_PASSIVE)


class SimNetwork:
    """A relay and its sensors. ``uplink(packet, t)`` gets every packet the relay forwards to the
    SNAP, with the simulated time it reaches the relay's UART."""

    def __init__(
        self, scenario: Scenario, clock: SimClock, uplink: Callable[[AmPacket, float], None], *, seed: int
    ) -> None:
        self.scenario = scenario
        self.clock = clock
        self.uplink = uplink
        self.rng = np.random.default_rng(seed)
        self.prng = random.Random(seed)
        self.counts: Counter[str] = Counter()
        ids = scenario.node_ids
        self.index = {node_id: k for k, node_id in enumerate(ids)}
        n = len(ids)
        bias = np.zeros(n)
        self.dead_at = np.full(n, math.inf)
        loss_faults: list[RadioLoss] = []
        for f in scenario.faults:
            if isinstance(f, Biased):
                bias[self.index[f.node]] += f.tx_offset_db
            elif isinstance(f, Dead):
                self.dead_at[self.index[f.node]] = -math.inf
            elif isinstance(f, Dies):
                self.dead_at[self.index[f.node]] = f.at_s
            elif isinstance(f, RadioLoss):
                loss_faults.append(f)
        self.radio = RadioChannel(
            scenario.radio, n, self.rng, bias, home_channel=scenario.channel, channel_seed=seed
        )
        losses = [
            BurstLoss(n, f.prob, f.burst, self.rng, None if f.node is None else self.index[f.node])
            for f in loss_faults
        ]
        self.timeline = Timeline(clock)
        self.air = Air(
            self.timeline, self.radio, scenario.timing, losses, self.dead_at, self.prng, self.counts
        )
        self.motes = [
            Mote(spec=s, index=k, channel=scenario.channel, tx_power=s.tx_power, home=scenario.channel)
            for k, s in enumerate(scenario.nodes)
        ]
        self.relay = self.motes[self.index[scenario.relay]]
        self._swept_at: dict[int, float] = {}
        """The last simulated time a sweep polled on each channel (what the quiet rule hears)."""
        self.sweep_time_s = 0.0
        """Simulated seconds of every sweep planned so far (what the sweeps take on real motes)."""

    # -- public ---------------------------------------------------------------------------

    def kill(self, node_id: int, at_s: float | None = None) -> None:
        """The sensor dies now (or at simulated time ``at_s``): it never answers again."""
        self.dead_at[self.index[node_id]] = self.clock.now() if at_s is None else at_s

    def alive(self, index: int, t: float | None = None) -> bool:
        return bool((self.clock.now() if t is None else t) < self.dead_at[index])

    def counters(self) -> dict[str, int]:
        return dict(self.counts)

    async def close(self) -> None:
        self.timeline.close()
        tasks = [mote.sweep.task for mote in self.motes if mote.sweep is not None]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)

    def from_host(self, packet: AmPacket) -> None:
        """A packet the relay took from the serial port (already ACKed on the serial line)."""
        if packet.group != self.scenario.group:
            self.counts["foreign_group"] += 1
            return
        relay = self.relay
        relay.heard_at = self.timeline.now()
        if relay.retune_at > self.timeline.now():
            # docs/protocol.md 10.1: what the relay takes while it retunes, it acts on after it.
            self.timeline.at(relay.retune_at + 1e-4, self._from_host, packet)
            return
        self._from_host(packet)

    def _from_host(self, packet: AmPacket) -> None:
        relay = self.relay
        if packet.dest in (relay.spec.id, BROADCAST) and self._retunes(relay, packet):
            # the relay's switch starts from the moment it took the order from its serial port
            relay.retune_at = self.timeline.now() + m.RELAY_SWITCH_MS / 1000.0
        if packet.dest in (relay.spec.id, BROADCAST):
            self.timeline.later(self.scenario.timing.processing_ms / 1000.0, self._handle, relay, packet)
        if packet.dest != relay.spec.id:
            self._send_on(packet)

    def _send_on(self, packet: AmPacket) -> None:
        """docs/protocol.md 3: every host frame not for the relay goes on the air, broadcast included."""
        relay = self.relay
        if packet.dest == BROADCAST:
            targets = [mo for mo in self.motes if mo is not relay]
        else:
            targets = [mo for mo in self.motes if mo.spec.id == packet.dest]
        self.counts["radio_from_relay"] += 1
        self.air.transmit(relay, targets, packet, self._arrive, unicast=packet.dest != BROADCAST)

    # -- the radio ------------------------------------------------------------------------

    def _arrive(self, target: Mote, src: Mote, packet: AmPacket) -> None:
        if packet.group == self.scenario.group:
            target.heard_at = self.timeline.now()
        if target is self.relay and packet.dest == SNAP_ADDRESS:
            self._forward(packet)
            return
        if packet.dest in (target.spec.id, BROADCAST):
            self.timeline.later(self.scenario.timing.processing_ms / 1000.0, self._handle, target, packet)

    def _forward(self, packet: AmPacket) -> None:
        if not self.alive(self.relay.index):
            return
        self.counts["to_host"] += 1
        self.uplink(packet, self.timeline.now())

    def _to_host(self, mote: Mote, message: m.Message, at: float | None = None) -> None:
        """Send ``message`` toward the SNAP (``at``: the simulated time it is sent, if not now)."""
        if at is not None:
            with self.timeline.as_of(at):
                self._to_host(mote, message)
            return
        packet = m.to_packet(message, dest=SNAP_ADDRESS, src=mote.spec.id, group=self.scenario.group)
        if mote is self.relay:
            self._forward(packet)
        else:
            self.air.transmit(mote, [self.relay], packet, self._arrive, unicast=True)

    # -- the commands ---------------------------------------------------------------------

    def _ack(
        self, mote: Mote, packet: AmPacket, acked: m.AmType, round_id: int, status: m.AckStatus
    ) -> float:
        """Send the ACK; the delay (s) after which it leaves."""
        self.counts[f"ack_{status.name.lower()}"] += 1
        delay = self.scenario.timing.processing_ms / 1000.0
        if packet.dest == BROADCAST:
            # docs/protocol.md 6: ACKs to a broadcast wait a random 0..20 ms so they rarely collide.
            delay = self.prng.uniform(0.0, self.scenario.timing.ack_delay_max_ms / 1000.0)
        ack = m.Ack(acked_type=int(acked), round=round_id, status=int(status))
        self.timeline.later(delay, self._to_host, mote, ack)
        return delay

    def _handle(self, mote: Mote, packet: AmPacket) -> None:
        if not self.alive(mote.index) or self.timeline.closed:
            return
        try:
            am_type = m.AmType(packet.am_type)
        except ValueError:
            self.counts["unknown_am_type"] += 1
            return
        try:
            message = m.decode_message(am_type, packet.payload)
        except m.MessageError:
            self.counts["bad_payload"] += 1
            if am_type in _ACKED:
                round_id = int.from_bytes(packet.payload[:2], "big") if len(packet.payload) >= 2 else 0
                self._ack(
                    mote,
                    packet,
                    am_type,
                    round_id if am_type != m.AmType.CONFIGURE else 0,
                    m.AckStatus.BAD_ARGUMENTS,
                )
            return
        if isinstance(message, m.Discover):
            delay = self.prng.uniform(0.0, message.backoff_ms / 1000.0)
            self.timeline.later(delay, self._announce, mote, message.nonce)
        elif isinstance(message, m.Configure):
            self._configure(mote, packet, message)
        elif isinstance(message, m.SetActive):
            self._set_active(mote, packet, message)
        elif isinstance(message, m.SetPassive):
            self._set_passive(mote, packet, message)
        else:
            self.counts["unexpected_message"] += 1

    def _announce(self, mote: Mote, nonce: int) -> None:
        if not self.alive(mote.index):
            return
        kind = m.RssiKind.ADC if self.scenario.rssi_kind == "adc" else m.RssiKind.DBM
        self._to_host(
            mote,
            m.Announce(
                nonce=nonce,
                fw_version=mote.fw_version,
                rssi_kind=int(kind),
                battery_mv=mote.spec.battery_at(self.timeline.now()),
                tx_power=mote.tx_power,
                flags=m.ANNOUNCE_FLAG_RELAY if mote is self.relay else 0,
                home_channel=mote.home if mote.fw_version == m.FW_VERSION_CHANNELS else None,
            ),
        )

    def _configure(self, mote: Mote, packet: AmPacket, c: m.Configure) -> None:
        if mote.fw_version == m.FW_VERSION_CHANNELS:
            wrong_channel = c.channel != 0 and c.channel not in self.scenario.channels
        else:
            wrong_channel = c.channel not in (0, mote.channel)
        bad = c.reply_timeout_ms == 0 or c.tx_power == 0 or wrong_channel
        if bad:
            self._ack(mote, packet, m.AmType.CONFIGURE, 0, m.AckStatus.BAD_ARGUMENTS)
            return
        mote.tx_power = c.tx_power
        mote.poll_interval_ms = c.poll_interval_ms
        mote.reply_timeout_ms = c.reply_timeout_ms
        delay = self._ack(mote, packet, m.AmType.CONFIGURE, 0, m.AckStatus.OK)
        if mote.fw_version == m.FW_VERSION_CHANNELS and c.channel != 0:
            if c.channel == mote.channel:
                mote.lease_at = self.timeline.now()
            else:
                self._order_retune(mote, c.channel, delay)

    # -- channels (version 2, docs/protocol.md section 7) ---------------------------------

    def _retunes(self, mote: Mote, packet: AmPacket) -> bool:
        """Whether this packet will send a version 2 node to another channel."""
        if mote.fw_version != m.FW_VERSION_CHANNELS:
            return False
        try:
            message = m.decode_message(packet.am_type, packet.payload)
        except m.MessageError:
            return False
        if isinstance(message, m.Configure):
            return message.channel not in (0, mote.channel) and message.channel in self.scenario.channels
        return (
            isinstance(message, m.SetPassive)
            and message.round == 0
            and packet.dest == BROADCAST
            and mote.away
        )

    def _order_retune(self, mote: Mote, channel: int, ack_delay_s: float) -> None:
        """Retune once the ACK has left; the relay SWITCH_MS after the order reached it."""
        now = self.timeline.now()
        if mote is self.relay:
            if mote.retune_at <= now:
                mote.retune_at = now + m.RELAY_SWITCH_MS / 1000.0
            self.timeline.at(mote.retune_at, self._retune, mote, channel)
            return
        after = ack_delay_s + self.scenario.timing.mac_backoff_ms / 1000.0 + airtime_s(4)
        self.timeline.later(after, self._retune, mote, channel)

    def _retune(self, mote: Mote, channel: int) -> None:
        if not self.alive(mote.index) or self.timeline.closed:
            return
        if mote.sweep is not None:  # a sweep never outlives the channel it ran on
            mote.sweep.task.cancel()
            mote.sweep = None
            self.counts["sweeps_aborted"] += 1
        now = self.timeline.now()
        mote.channel = channel
        mote.heard_at = mote.lease_at = now
        mote.away_epoch += 1
        self.counts["retunes_home" if channel == mote.home else "retunes_away"] += 1
        if mote.away:
            self._arm_away(mote)

    def _arm_away(self, mote: Mote) -> None:
        due = min(mote.heard_at + m.CHANNEL_QUIET_S, mote.lease_at + m.CHANNEL_LEASE_S)
        self.timeline.at(max(due, self.timeline.now()), self._away_check, mote, mote.away_epoch)

    def _away_check(self, mote: Mote, epoch: int) -> None:
        if epoch != mote.away_epoch or not mote.away:
            return
        now = self.timeline.now()
        if any(mo.sweep is not None and mo.channel == mote.channel for mo in self.motes):
            mote.heard_at = now  # a sweep on this channel: POLLs every poll interval
        mote.heard_at = max(mote.heard_at, min(now, self._swept_at.get(mote.channel, -math.inf)))
        if now >= mote.lease_at + m.CHANNEL_LEASE_S - 1e-9:
            self.counts["home_by_lease"] += 1
            self._retune(mote, mote.home)
        elif now >= mote.heard_at + m.CHANNEL_QUIET_S - 1e-9:
            self.counts["home_by_quiet"] += 1
            self._retune(mote, mote.home)
        else:
            self._arm_away(mote)

    def _set_active(self, mote: Mote, packet: AmPacket, c: m.SetActive) -> None:
        if c.round == 0 or c.polls == 0 or c.first > c.last:
            self._ack(mote, packet, m.AmType.SET_ACTIVE, c.round, m.AckStatus.BAD_ARGUMENTS)
            return
        if mote.sweep is not None:
            same = mote.sweep.command.round == c.round
            self.counts["set_active_resend" if same else "set_active_busy"] += 1
            self._ack(
                mote, packet, m.AmType.SET_ACTIVE, c.round, m.AckStatus.OK if same else m.AckStatus.BUSY
            )
            return
        self._ack(mote, packet, m.AmType.SET_ACTIVE, c.round, m.AckStatus.OK)
        if c == mote.last_command and mote.last_done is not None:
            # A resend that crossed the ACK, or a lost ACTIVE_DONE: the same ACTIVE_DONE again.
            self.counts["active_done_repeat"] += 1
            self.timeline.later(
                2 * self.scenario.timing.processing_ms / 1000.0, self._to_host, mote, mote.last_done
            )
            return
        mote.last_command = None
        mote.last_done = None
        task = asyncio.get_running_loop().create_task(
            self._run_sweep(mote, c, self.timeline.now() + 2 * self.scenario.timing.processing_ms / 1000.0),
            name=f"sim-sweep-{mote.spec.id}",
        )
        task.add_done_callback(self._sweep_ended)
        mote.sweep = Sweep(command=c, task=task)

    def _set_passive(self, mote: Mote, packet: AmPacket, c: m.SetPassive) -> None:
        sweep = mote.sweep
        if sweep is not None and c.round not in (0, sweep.command.round):
            self._ack(mote, packet, m.AmType.SET_PASSIVE, c.round, m.AckStatus.UNKNOWN_ROUND)
            return
        if sweep is not None:
            # At once: the task is cancelled here, so nothing more of that sweep is sent.
            sweep.task.cancel()
            mote.sweep = None
            self.counts["sweeps_aborted"] += 1
        delay = self._ack(mote, packet, m.AmType.SET_PASSIVE, c.round, m.AckStatus.OK)
        if (
            mote.fw_version == m.FW_VERSION_CHANNELS
            and c.round == 0
            and packet.dest == BROADCAST
            and mote.away
        ):
            self._order_retune(mote, mote.home, delay)  # docs/protocol.md 7.1: "told"

    # -- the sweep ------------------------------------------------------------------------

    def _link_state(self, t: float) -> LinkState:
        busy = np.array([mo.sweep is not None for mo in self.motes])
        return LinkState(
            specs=[mo.spec for mo in self.motes],
            tx_power_dbm=np.array([pa_output_dbm(mo.tx_power) for mo in self.motes]),
            battery_mv=np.array([mo.spec.battery_at(t) for mo in self.motes], dtype=np.int64),
            dead_at=self.dead_at,
            busy=busy,
            rssi_kind=self.scenario.rssi_kind,
            band_mhz=self.scenario.radio.band_mhz,
            timing=self.scenario.timing,
            extra_loss=self.air.extra_loss if self.air.losses else None,
            channel=np.array([mo.channel for mo in self.motes], dtype=np.int64),
        )

    def plan(self, mote: Mote, c: m.SetActive, t0: float) -> SweepPlan:
        ids = [i for i in range(c.first, c.last + 1) if i != mote.spec.id] if c.last - c.first < 70000 else []
        # A sensor on another channel is as good as absent: it costs polls and timeouts.
        present = np.array(
            [
                self.index[i]
                for i in ids
                if i in self.index and self.motes[self.index[i]].channel == mote.channel
            ],
            dtype=np.int64,
        )
        args = SweepArgs(
            active=mote.index,
            peers=present,
            absent=len(ids) - present.size,
            polls=c.polls,
            give_up=c.give_up,
            interval_s=mote.poll_interval_ms / 1000.0,
            timeout_s=mote.reply_timeout_ms / 1000.0,
            report_airtime_s=0.0 if mote is self.relay else REPORT_AIRTIME_S,
        )
        return plan_sweep(args, t0, self.radio, self._link_state(t0))

    def _sweep_ended(self, task: asyncio.Task[None]) -> None:
        if not task.cancelled() and task.exception() is not None:
            # A bug in the simulator: say so loudly, the sweep is lost either way.
            self.counts["sweep_errors"] += 1
            log.error("simulated sweep failed", exc_info=task.exception())

    async def _run_sweep(self, mote: Mote, c: m.SetActive, t0: float) -> None:
        try:
            await self.clock.sleep_until(t0)
            plan = self.plan(mote, c, t0)
            self._swept_at[mote.channel] = plan.t_end
            self.sweep_time_s += plan.t_end - t0
            self.counts["sweeps"] += 1
            self.counts["exchanges"] += plan.peer.size
            sent = await self._emit_reports(mote, c.round, plan)
            await self.clock.sleep_until(plan.t_end)
            if sent is None or not self.alive(mote.index, plan.t_end):
                self.counts["sweeps_died"] += 1
                return
            reports, replies = sent
            done = m.ActiveDone(round=c.round, polls_sent=plan.polls_sent, replies=replies, reports=reports)
            self._to_host(mote, done, at=plan.t_end)
            mote.last_command = c
            mote.last_done = done
        finally:
            if mote.sweep is not None and mote.sweep.task is asyncio.current_task():
                mote.sweep = None

    async def _emit_reports(self, mote: Mote, round_id: int, plan: SweepPlan) -> tuple[int, int] | None:
        """Send the plan's exchanges, three to an RSSI_REPORT, each when its last reply is in.

        Returns (reports, replies), or None if the active sensor died on the way.
        """
        batch: list[m.Exchange] = []
        reports = 0
        replies = 0
        n = plan.peer.size

        async def send(t: float) -> bool:
            nonlocal reports, batch
            await self.clock.sleep_until(t)
            if not self.alive(mote.index, t):
                return False
            report = m.RssiReport(round=round_id, report_seq=reports % 256, exchanges=tuple(batch))
            self._to_host(mote, report, at=t)
            self.counts["reports_sent"] += 1
            reports += 1
            batch = []
            return True

        for k in range(n):
            peer = int(plan.peer[k])
            t = float(plan.t_reply[k])
            if t >= self.dead_at[peer]:
                continue  # the peer died (at run time) before this exchange
            batch.append(
                m.Exchange(
                    peer=self.motes[peer].spec.id,
                    seq=int(plan.seq[k]),
                    rssi_at_active=int(plan.rssi_at_active[k]),
                    rssi_at_peer=int(plan.rssi_at_peer[k]),
                )
            )
            replies += 1
            if len(batch) == m.MAX_EXCHANGES_PER_REPORT and not await send(t):
                return None
        if batch and not await send(plan.t_end):
            return None
        return reports, replies
