"""Does the daemon's streaming keep up with the serial line? A whole round through the real worker.

    python -m benchmarks.stream_follow [--sizes 160 1000] [--rate 140.5]

Feeds one round of ``benchmarks.synthetic`` networks (degree about 12, one poll per pair, three
exchanges a report) to ``snapd.daemon.worker.Tracker`` - the daemon's own estimator process, with
the defaults of ``[estimator]`` - at the 57600-baud line's report rate, as ``Scheduler.stored``
hands it the stored samples, and times what a user sees: how many streaming positions came out,
how long after the last report the positions that include it came (``behind``: the queue a slow
worker leaves), and how many reports went to the worker together (``batched``). A small batch
solve queued after the stream marks when the worker has finished with it.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import time

from benchmarks.recursive_speed import LINE_REPORTS_PER_S
from benchmarks.synthetic import make_network, reports
from snapd.config import EstimatorSettings
from snapd.daemon.worker import SolveFailed, Tracker
from snapd.domain import Positions


async def follow(n: int, rate: float, seed: int) -> dict[str, float]:
    net = make_network(n, degree=12.0, seed=seed)
    round_reports = list(reports(net))
    tracker = Tracker(net.calibration, {}, EstimatorSettings())
    served: list[float] = []

    def publish(positions: Positions) -> None:
        served.append(time.perf_counter())

    try:
        tracker.warm_up()
        start = time.perf_counter()
        for k, report in enumerate(round_reports):
            due = start + k / rate
            await asyncio.sleep(max(0.0, due - time.perf_counter()))
            tracker.feed(1, report, publish)
        fed = time.perf_counter()
        with contextlib.suppress(SolveFailed):  # a barrier: it runs after every update queued before it
            await tracker.solve(2, round_reports[0])
        done = time.perf_counter()
    finally:
        await tracker.close()
    return {
        "sensors": n,
        "reports": len(round_reports),
        "feed_s": fed - start,
        "behind_s": done - fed,
        "positions": len(served),
        "batched": getattr(tracker, "reports_batched", 0),
        "jobs": tracker.update_timing.count,
        "worker_s": tracker.update_timing.seconds,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[160, 1000])
    parser.add_argument("--rate", type=float, default=LINE_REPORTS_PER_S, help="reports per second")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    print(f"reports fed at {args.rate:.1f}/s (the 57600-baud line's rate for three-exchange reports)")
    print(
        "| sensors | reports | feeding (s) | behind at the end (s) | positions served | reports batched"
        " | worker jobs | worker time (s) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for n in args.sizes:
        r = asyncio.run(follow(n, args.rate, args.seed))
        print(
            f"| {r['sensors']} | {r['reports']} | {r['feed_s']:.1f} | {r['behind_s']:.2f} | {r['positions']}"
            f" | {r['batched']} | {r['jobs']} | {r['worker_s']:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
