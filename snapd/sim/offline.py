"""Measurements without the protocol: a round computed directly, the paper's calibration phase,
and large fields (thousands of sensors) that version 1's single hop cannot run.

Every function returns ``snapd.domain.Sample`` rows (the measurements CSV) and is deterministic
for a given seed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from snapd.domain import Sample
from snapd.formats import PositionRow
from snapd.sim.faults import Biased, Dead
from snapd.sim.radio import FloatArray, RadioChannel, pa_output_dbm, quantize, receive_probability
from snapd.sim.scenario import Scenario
from snapd.sim.sweep import LinkState, SweepArgs, plan_sweep

GOLOMB_MARKS = {
    2: (0, 1),
    3: (0, 1, 3),
    4: (0, 1, 4, 6),
    5: (0, 1, 4, 9, 11),
    6: (0, 1, 4, 10, 12, 17),
    7: (0, 1, 4, 10, 18, 23, 25),
    8: (0, 1, 4, 9, 15, 22, 32, 34),
}
"""Optimal Golomb rulers: marks whose pairwise differences are all distinct."""


def round_samples(
    scenario: Scenario,
    *,
    polls: int = 20,
    seed: int | None = None,
    round_id: int = 1,
    channels: Sequence[int] = (),
) -> list[Sample]:
    """One round, every sensor active in turn, as the SNAP would record it (no serial line).

    With ``channels``, one pass per channel in turn (every sensor active once on each, all of
    them tuned to it: the offline round does not model protocol 1 sensors staying home), each
    sample labelled with its channel, the radio's per-(link, channel) shadowing as in the
    simulated network (``RadioChannel.shadow_on``). Without, the one-channel round as before."""
    draw_seed = scenario.seed if seed is None else seed
    rng = np.random.default_rng(draw_seed)
    n = len(scenario.nodes)
    bias = np.zeros(n)
    dead_at = np.full(n, math.inf)
    index = {node.id: k for k, node in enumerate(scenario.nodes)}
    for f in scenario.faults:
        if isinstance(f, Biased):
            bias[index[f.node]] += f.tx_offset_db
        elif isinstance(f, Dead):
            dead_at[index[f.node]] = -math.inf
    if channels:
        radio = RadioChannel(
            scenario.radio, n, rng, bias, home_channel=scenario.channel, channel_seed=draw_seed
        )
    else:
        radio = RadioChannel(scenario.radio, n, rng, bias)
    base = LinkState(
        specs=list(scenario.nodes),
        tx_power_dbm=np.array([pa_output_dbm(s.tx_power) for s in scenario.nodes]),
        battery_mv=np.array([s.battery_mv for s in scenario.nodes], dtype=np.int64),
        dead_at=dead_at,
        busy=np.zeros(n, dtype=bool),
        rssi_kind=scenario.rssi_kind,
        band_mhz=scenario.radio.band_mhz,
        timing=scenario.timing,
    )
    samples: list[Sample] = []
    t = 0.0
    passes: list[int | None] = list(channels) if channels else [None]
    for label in passes:
        tuned = None if label is None else np.full(n, label, dtype=np.int64)
        links = dataclasses.replace(base, channel=tuned)
        t = _sweeps(scenario, radio, links, dead_at, polls, t, round_id, label, samples)
    return samples


def _sweeps(
    scenario: Scenario,
    radio: RadioChannel,
    links: LinkState,
    dead_at: FloatArray,
    polls: int,
    t: float,
    round_id: int,
    channel: int | None,
    samples: list[Sample],
) -> float:
    """Every sensor active once from time ``t`` on (one pass), its samples appended; the end time."""
    n = len(scenario.nodes)
    kind = scenario.rssi_kind
    for a in range(n):
        if dead_at[a] <= t:
            continue
        peers = np.array([k for k in range(n) if k != a], dtype=np.int64)
        args = SweepArgs(
            active=a, peers=peers, absent=0, polls=polls, give_up=0, interval_s=0.1, timeout_s=0.05
        )
        plan = plan_sweep(args, t, radio, links)
        a_spec = scenario.nodes[a]
        for k in range(plan.peer.size):
            p_spec = scenario.nodes[int(plan.peer[k])]
            seq, when = int(plan.seq[k]), round(float(plan.t_reply[k]), 4)
            samples.append(
                Sample(tx=p_spec.id, rx=a_spec.id, rssi=float(plan.rssi_at_active[k]), kind=kind,
                       round=round_id, seq=seq, t=when, battery_mv=a_spec.battery_mv, tx_power=p_spec.tx_power,
                       channel=channel, active=a_spec.id if channel is not None else None)
            )  # fmt: skip
            samples.append(
                Sample(tx=a_spec.id, rx=p_spec.id, rssi=float(plan.rssi_at_peer[k]), kind=kind,
                       round=round_id, seq=seq, t=when, battery_mv=p_spec.battery_mv, tx_power=a_spec.tx_power,
                       channel=channel, active=a_spec.id if channel is not None else None)
            )  # fmt: skip
        t = plan.t_end
    return t


def calibration_layout(scenario: Scenario, *, longest_m: float | None = None) -> Scenario:
    """The scenario's first sensors (up to 8) on a line at Golomb-ruler marks: every pair at a
    different, known distance, from ``longest_m / last mark`` up to ``longest_m``.

    The default is the scenario's area diagonal (10 m without an area), but no further than
    where a link's mean power is still 2 sigma + 6 dB above the sensitivity floor, so that
    the fit is not biased by the links that fade out."""
    count = min(len(scenario.nodes), max(GOLOMB_MARKS))
    if count < 2:
        raise ValueError("a calibration session needs at least two sensors")
    marks = GOLOMB_MARKS[count]
    prm = scenario.radio
    margin_db = prm.p0_dbm - prm.sensitivity_dbm - 2.0 * prm.static_sigma_db - 6.0
    reach = 10.0 ** (margin_db / (10.0 * prm.n_p))
    longest = longest_m if longest_m is not None else min(math.hypot(*scenario.area) or 10.0, reach)
    unit = longest / marks[-1]
    nodes = tuple(
        dataclasses.replace(spec, x=round(mark * unit, 4), y=0.0, path=())
        for spec, mark in zip(scenario.nodes[:count], marks, strict=True)
    )
    ids = {n.id for n in nodes}
    faults = tuple(f for f in scenario.faults if getattr(f, "node", None) in ids or not hasattr(f, "node"))
    return dataclasses.replace(scenario, nodes=nodes, faults=faults, relay=nodes[0].id)


def calibration_session(
    scenario: Scenario, *, polls: int = 20, seed: int | None = None, longest_m: float | None = None
) -> tuple[list[Sample], list[PositionRow]]:
    """The paper's calibration phase: sensors at known distances, all pairs measured.

    Returns the measurements and the positions, the two inputs of ``snapd calibrate``.
    """
    layout = calibration_layout(scenario, longest_m=longest_m)
    samples = round_samples(layout, polls=polls, seed=seed)
    rows = [PositionRow(id=n.id, x=n.x, y=n.y) for n in layout.nodes]
    return samples, rows


def field_samples(
    scenario: Scenario,
    *,
    polls: int = 1,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Sample]:
    """Measurements of a large field: every directed link whose mean power is within reach.

    Uses the same model as the protocol path (path loss, symmetric + asymmetric shadowing,
    per-node offsets, fading, noise, the loss curve), but per link rather than as N x N
    matrices, so that thousands of sensors fit in memory. Walls are ignored here.
    ``progress(done, total)`` is told after each of the ``2 * polls`` passes (one direction, one
    poll, every link).
    """
    from scipy.spatial import cKDTree

    prm = scenario.radio
    rng = np.random.default_rng(scenario.seed if seed is None else seed)
    pos = np.array([[n.x, n.y] for n in scenario.nodes])
    n = pos.shape[0]
    spread = prm.static_sigma_db + prm.fading_db
    reach_db = prm.p0_dbm - prm.sensitivity_dbm + 3.0 * spread
    reach_m = 10.0 ** (reach_db / (10.0 * prm.n_p))
    pairs = np.asarray(cKDTree(pos).query_pairs(reach_m, output_type="ndarray"), dtype=np.int64).reshape(
        -1, 2
    )
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    i, j = pairs[:, 0], pairs[:, 1]
    d: FloatArray = np.maximum(np.hypot(*(pos[i] - pos[j]).T), 0.1)
    bias = np.zeros(n)
    for f in scenario.faults:
        if isinstance(f, Biased):
            bias[[k for k, s in enumerate(scenario.nodes) if s.id == f.node]] += f.tx_offset_db
    tx_off: FloatArray = np.asarray(rng.normal(0.0, prm.tx_offset_db, n) + bias)
    rx_off: FloatArray = np.asarray(rng.normal(0.0, prm.rx_offset_db, n))
    sym = rng.normal(0.0, prm.shadowing_db, i.size) + rng.normal(0.0, prm.drift_db, i.size)
    fade = rng.normal(0.0, prm.fading_db, i.size)
    base = prm.p0_dbm - 10.0 * prm.n_p * np.log10(d) + sym + fade
    samples: list[Sample] = []
    ids = np.array([s.id for s in scenario.nodes])
    battery = np.array([s.battery_mv for s in scenario.nodes])
    passes = 0
    for tx, rx in ((i, j), (j, i)):
        mean = base + tx_off[tx] + rx_off[rx] + rng.normal(0.0, prm.asymmetry_db, i.size)
        for seq in range(polls):
            power = mean + rng.normal(0.0, prm.noise_db, i.size)
            heard = rng.random(i.size) < receive_probability(power, prm)
            reading = np.empty(i.size, dtype=np.int64)
            for mv in np.unique(battery[rx]):
                at = battery[rx] == mv
                reading[at] = quantize(power[at], scenario.rssi_kind, float(mv), prm.band_mhz)
            kind = scenario.rssi_kind
            samples += [
                Sample(
                    tx=int(t_id), rx=int(r_id), rssi=float(v), kind=kind, round=1, seq=seq, battery_mv=int(mv)
                )
                for t_id, r_id, v, mv in zip(
                    ids[tx[heard]], ids[rx[heard]], reading[heard], battery[rx[heard]], strict=True
                )
            ]
            passes += 1
            if progress is not None:
                progress(passes, 2 * polls)
    return samples
