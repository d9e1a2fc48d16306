"""How much faster than real time the simulator runs a 100-sensor round (the hall scenario).

The whole wire path is real: the probe host (``snapd.sim.probe``) sends SET_ACTIVE to each of the
hall's 100 sensors in turn over the pty and decodes every RSSI_REPORT (about 52,000 for 20
polls; the hall's connectivity is partial). Real time is what the sweeps take on real motes:
the sum of their simulated durations (99 peers x 20 polls x 100 ms each, give or take timeouts),
which no lag of the simulator can inflate. The speed is that over the round's wall time; at a
time scale the simulator cannot keep up with, the simulated clock runs ahead of the motes and
the speed is what the simulator manages, not the time scale. A run counts only if no frame was
lost on the way (relay queue, radio), so the speed is not bought with lost data.
Target (issue 3): at least 10x real time.

    .venv/bin/python -m benchmarks.sim_speed [--polls 20] [--time-scale 1000 3000 10000]
"""

from __future__ import annotations

import argparse
import asyncio

from benchmarks.sim_round import run_round
from snapd.sim import EmbeddedSimulator
from snapd.sim.probe import SimHost


async def one(scale: float, polls: int, seed: int) -> None:
    sim = await EmbeddedSimulator.start("hall", seed=seed, time_scale=scale)
    host = await SimHost(sim.device_path, keep=False).open()
    try:
        r = await run_round(sim, host, 1, polls, 100, 50)
        c = sim.counters()
        drops = c.get("dropped_queue_full", 0)
        real_s = sim.network.sweep_time_s
        print(
            f"time scale {scale:>7g}: sweeps {real_s:8.1f} s of real time in {r.wall_s:6.2f} s wall = "
            f"{real_s / r.wall_s:6.1f}x real time (simulated clock {r.sim_s:8.1f} s); "
            f"{r.exchanges} exchanges, {r.reports} reports, {r.lost_reports} lost, relay queue drops {drops}"
        )
    finally:
        host.close()
        await sim.close()


async def main(scales: list[float], polls: int, seed: int) -> None:
    for scale in scales:
        await one(scale, polls, seed)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--polls", type=int, default=20)
    parser.add_argument("--time-scale", type=float, nargs="+", default=[1000.0, 3000.0, 10000.0])
    parser.add_argument("--seed", type=int, default=1)
    a = parser.parse_args()
    asyncio.run(main(a.time_scale, a.polls, a.seed))
