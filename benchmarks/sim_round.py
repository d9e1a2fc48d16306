"""One round of a simulated network at time scale 1, against the radio-airtime bound.

The host side is ``snapd.sim.probe`` (the project's codec over the real pty, no daemon), so the
figure is the simulator's own: the time from the first SET_ACTIVE to the last ACTIVE_DONE, in
simulated seconds. The bound is the sum of the CC1000 on-air times, preamble included, of every
radio frame the round needs, with no idle time: per sensor, its SET_ACTIVE and ACK (unless it is
the relay), polls x peers POLLs and POLL_REPLYs, its RSSI_REPORTs and ACTIVE_DONE (unless it is
the relay, whose reports go straight to the serial port).

    .venv/bin/python -m benchmarks.sim_round [--scenario paper-exp1] [--polls 20] [--time-scale 1]
"""

from __future__ import annotations

import argparse
import asyncio
import math
import time
from dataclasses import dataclass

from snapd.sim import EmbeddedSimulator
from snapd.sim.probe import Heard, SimHost
from snapd.sim.sweep import POLL_PAYLOAD, REPLY_PAYLOAD
from snapd.sim.timing import airtime_s
from snapd.wire import frames
from snapd.wire import messages as m

SET_ACTIVE_PAYLOAD = 9
ACK_PAYLOAD = 4
DONE_PAYLOAD = 8


def airtime_bound_s(ids: list[int], relay: int, polls: int) -> float:
    """Sum of the on-air times of every radio frame of one round (no idle time)."""
    total = 0.0
    for node in ids:
        exchanges = (len(ids) - 1) * polls
        total += exchanges * (airtime_s(POLL_PAYLOAD) + airtime_s(REPLY_PAYLOAD))
        if node == relay:
            continue
        full, rest = divmod(exchanges, m.MAX_EXCHANGES_PER_REPORT)
        total += full * airtime_s(4 + 8 * m.MAX_EXCHANGES_PER_REPORT)
        total += airtime_s(4 + 8 * rest) if rest else 0.0
        total += airtime_s(SET_ACTIVE_PAYLOAD) + airtime_s(ACK_PAYLOAD) + airtime_s(DONE_PAYLOAD)
    return total


@dataclass(frozen=True)
class RoundResult:
    sim_s: float
    wall_s: float
    exchanges: int
    reports: int
    lost_reports: int


async def run_round(
    sim: EmbeddedSimulator, host: SimHost, round_id: int, polls: int, interval_ms: int, timeout_ms: int
) -> RoundResult:
    """Configure, then every sensor active in turn; returns the round's figures."""
    ids = sorted(sim.scenario.node_ids)
    await host.send(frames.BROADCAST, m.Configure(0x80, 0, interval_ms, timeout_ms))
    await asyncio.sleep(0.05)
    done: asyncio.Queue[m.ActiveDone] = asyncio.Queue()
    seen = {"reports": 0, "exchanges": 0}

    def on_message(h: Heard) -> None:
        if isinstance(h.message, m.RssiReport):
            seen["reports"] += 1
            seen["exchanges"] += len(h.message.exchanges)
        elif isinstance(h.message, m.ActiveDone):
            done.put_nowait(h.message)

    host.on_message = on_message
    sent_reports = 0
    sweep_s = (len(ids) - 1) * polls * max(interval_ms, timeout_ms) / 1000.0
    wall0, sim0 = time.perf_counter(), sim.now()
    for node in ids:
        await host.send(node, m.SetActive(round=round_id, polls=polls, first=ids[0], last=ids[-1], give_up=0))
        result = await asyncio.wait_for(done.get(), timeout=3 * sweep_s / sim.time_scale + 10)
        sent_reports += result.reports
    sim1, wall1 = sim.now(), time.perf_counter()
    host.on_message = None
    return RoundResult(
        sim1 - sim0, wall1 - wall0, seen["exchanges"], seen["reports"], sent_reports - seen["reports"]
    )


async def main(scenario: str, polls: int, time_scale: float, seed: int) -> None:
    sim = await EmbeddedSimulator.start(scenario, seed=seed, time_scale=time_scale)
    host = await SimHost(sim.device_path, keep=False).open()
    try:
        ids = sorted(sim.scenario.node_ids)
        bound = airtime_bound_s(ids, sim.scenario.relay, polls)
        print(f"{scenario}: {len(ids)} sensors, {polls} polls, time scale {time_scale:g}")
        print(f"airtime bound {bound:.3f} s ({(len(ids) - 1) * len(ids) * polls} exchanges)")
        for round_id, (interval, timeout) in enumerate(((100, 50), (0, 50)), start=1):
            r = await run_round(sim, host, round_id, polls, interval, timeout)
            print(
                f"poll_interval {interval:3d} ms, reply_timeout {timeout} ms: round {r.sim_s:.3f} s simulated "
                f"({r.wall_s:.2f} s wall), {r.sim_s / bound:.3f} x the bound; "
                f"{r.exchanges} exchanges in {r.reports} reports, {r.lost_reports} reports lost"
            )
        counters = sim.counters()
        print(
            f"relay queue drops {counters.get('dropped_queue_full', 0)}, radio losses {counters.get('radio_lost', 0)}"
        )
        assert math.isfinite(bound)
    finally:
        host.close()
        await sim.close()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-exp1")
    parser.add_argument("--polls", type=int, default=20)
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=1)
    a = parser.parse_args()
    asyncio.run(main(a.scenario, a.polls, a.time_scale, a.seed))
