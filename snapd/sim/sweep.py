"""One active sensor's sweep, planned at once with numpy: every poll, reply and reading.

docs/protocol.md section 5 (SET_ACTIVE): for each id in ``first..last`` other than its own, the active sensor
sends ``polls`` POLLs, each waiting up to ``reply_timeout_ms`` for the POLL_REPLY; consecutive
POLLs start ``max(poll_interval_ms, time until the reply or the timeout)`` apart; with
``give_up`` > 0 a peer that missed ``give_up`` POLLs in a row is skipped.

The channel is sampled at the nominal poll times (a fixed spacing); the actual times then
follow from which replies came. With the power-up settings (interval 100 ms > timeout 50 ms)
the two are the same; otherwise the fading is sampled at most a few timeouts off, far below
its correlation time.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from snapd.sim.radio import BoolArray, FloatArray, IntArray, RadioChannel, quantize
from snapd.sim.scenario import NodeSpec, Timing
from snapd.sim.timing import airtime_s

POLL_PAYLOAD = 4
REPLY_PAYLOAD = 6


@dataclass(frozen=True, slots=True)
class SweepArgs:
    active: int
    """The active sensor's index."""
    peers: IntArray
    """Indexes of the sensors that exist among ``first..last`` (without the active), in id order."""
    absent: int
    """How many ids in ``first..last`` have no sensor: they cost polls and timeouts, nothing else."""
    polls: int
    give_up: int
    interval_s: float
    timeout_s: float
    report_airtime_s: float = 0.0
    """On-air time of a full RSSI_REPORT from the active (0 when it is the relay: serial only)."""


@dataclass(frozen=True, slots=True)
class SweepPlan:
    """What the sweep will do. Exchange arrays are in time order (by peer id, then seq)."""

    peer: IntArray
    """Index of the peer of each exchange whose reply came."""
    seq: IntArray
    t_reply: FloatArray
    """Simulated time at which the active has the reply (and can report it)."""
    rssi_at_active: IntArray
    rssi_at_peer: IntArray
    polls_sent: int
    t_end: float


@dataclass(frozen=True, slots=True)
class LinkState:
    """What the planner needs to know of the motes, by index."""

    specs: list[NodeSpec]
    tx_power_dbm: FloatArray
    battery_mv: IntArray
    dead_at: FloatArray
    """Simulated time from which each node is dead (inf while alive)."""
    busy: BoolArray
    """Nodes that are active themselves and do not answer POLLs."""
    rssi_kind: str
    band_mhz: int
    timing: Timing
    extra_loss: Callable[[int, IntArray, int], BoolArray] | None = None
    """(active, peers, n_polls) -> lost[peer, poll] from a radio-loss fault, or None."""
    channel: IntArray | None = None
    """The channel each node is tuned to (None: all on the home channel)."""


def _positions(specs: list[NodeSpec], idx: IntArray, t: FloatArray) -> FloatArray:
    out = np.empty((*t.shape, 2))
    for row, i in enumerate(idx):
        out[row] = specs[int(i)].positions(t[row])
    return out


def _give_up_mask(missed: BoolArray, give_up: int) -> BoolArray:
    """Which polls are sent: after ``give_up`` misses in a row, none for that peer."""
    sent = np.ones(missed.shape, dtype=bool)
    if give_up <= 0:
        return sent
    streak = np.zeros(missed.shape[0], dtype=np.int64)
    stopped = np.zeros(missed.shape[0], dtype=bool)
    for k in range(missed.shape[1]):
        sent[:, k] = ~stopped
        streak = np.where(missed[:, k], streak + 1, 0)
        stopped |= streak >= give_up
    return sent


def plan_sweep(args: SweepArgs, t0: float, radio: RadioChannel, links: LinkState) -> SweepPlan:
    """Plan a whole sweep starting at ``t0``: vectorized over peers and polls."""
    rng = radio.rng
    tm = links.timing
    n_peers, k_polls = args.peers.size, args.polls
    miss_spacing = max(args.interval_s, args.timeout_s)
    absent_polls = args.absent * (min(k_polls, args.give_up) if args.give_up > 0 else k_polls)
    if n_peers == 0:
        return SweepPlan(
            peer=np.empty(0, np.int64),
            seq=np.empty(0, np.int64),
            t_reply=np.empty(0),
            rssi_at_active=np.empty(0, np.int64),
            rssi_at_peer=np.empty(0, np.int64),
            polls_sent=absent_polls,
            t_end=t0 + absent_polls * miss_spacing,
        )
    shape = (n_peers, k_polls)
    # Time from the poll's start to the reply in the active's hands: two airtimes, the peer's
    # turnaround and its CSMA backoff.
    reply_time = (
        airtime_s(POLL_PAYLOAD)
        + tm.turnaround_ms / 1000.0
        + rng.uniform(0.0, tm.mac_backoff_ms / 1000.0, shape)
        + airtime_s(REPLY_PAYLOAD)
    )
    nominal = max(args.interval_s, min(args.timeout_s, float(reply_time.mean())))
    slot = np.arange(n_peers)[:, None] * k_polls + np.arange(k_polls)[None, :]
    t_nom = np.asarray(t0 + slot * nominal, dtype=np.float64)

    a = args.active
    a_idx = np.full(shape, a, dtype=np.int64).ravel()
    p_idx = np.repeat(args.peers, k_polls)
    pos_a = links.specs[a].positions(t_nom).reshape(-1, 2)
    pos_p = _positions(links.specs, args.peers, t_nom).reshape(-1, 2)
    fade = radio.fading(a, args.peers, t_nom).ravel()
    channel = None if links.channel is None else int(links.channel[a])
    to_peer = radio.mean_power(a_idx, p_idx, pos_a, pos_p, links.tx_power_dbm[a_idx], channel) + fade
    to_active = radio.mean_power(p_idx, a_idx, pos_p, pos_a, links.tx_power_dbm[p_idx], channel) + fade
    to_peer = (to_peer + radio.noise(to_peer.shape)).reshape(shape)
    to_active = (to_active + radio.noise(to_active.shape)).reshape(shape)

    alive = (t_nom < links.dead_at[args.peers][:, None]) & ~links.busy[args.peers][:, None]
    heard_poll = radio.received(to_peer) & alive
    replied = heard_poll & radio.received(to_active) & (reply_time <= args.timeout_s)
    if links.extra_loss is not None:
        replied &= ~links.extra_loss(a, args.peers, k_polls)
    sent = _give_up_mask(~replied, args.give_up)
    replied &= sent

    # Every third reply completes an RSSI_REPORT, which the active sends (half duplex) before
    # its next POLL: that poll waits for the report's airtime if the interval has not covered it.
    busy = np.zeros(shape)
    if args.report_airtime_s > 0.0:
        count = np.cumsum(replied.ravel()).reshape(shape)
        busy = np.where(replied & (count % 3 == 0), args.report_airtime_s, 0.0)
    spacing = np.where(replied, np.maximum(args.interval_s, reply_time + busy), miss_spacing) * sent
    block = spacing.sum(axis=1)
    # Blocks run in id order; absent ids sit among them, but where exactly only shifts times by
    # whole blocks of timeouts, so they are put first.
    starts = t0 + absent_polls * miss_spacing + np.concatenate(([0.0], np.cumsum(block)[:-1]))
    poll_start = starts[:, None] + np.cumsum(spacing, axis=1) - spacing
    t_reply = poll_start + reply_time

    rows, cols = np.nonzero(replied)
    kind, band = links.rssi_kind, links.band_mhz
    at_active = quantize(to_active[rows, cols], kind, float(links.battery_mv[a]), band)
    at_peer = np.empty(rows.size, dtype=np.int64)
    for j in np.unique(rows):
        sel = rows == j
        battery = float(links.battery_mv[int(args.peers[j])])
        at_peer[sel] = quantize(to_peer[j, cols[sel]], kind, battery, band)
    return SweepPlan(
        peer=args.peers[rows],
        seq=cols.astype(np.int64),
        t_reply=t_reply[rows, cols],
        rssi_at_active=at_active,
        rssi_at_peer=at_peer,
        polls_sent=int(sent.sum()) + absent_polls,
        t_end=float(t0 + absent_polls * miss_spacing + block.sum()),
    )
