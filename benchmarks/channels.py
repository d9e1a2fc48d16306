"""Rounds over several radio channels: served accuracy, its bound and the round time.

The daemon (in process, its real link, relay client, rounds, store and estimator worker) runs
rounds over ``sim://lab-2g4`` (ten CC2420 sensors, 2.4 GHz, protocol version 2) on 1, 2, 4 and 8
channels, in two budgets:

- equal airtime: ``--polls`` POLLs per peer in all, split over the channels (8 -> 8, 4+4, 2x4, 1x8);
- equal polls per channel: ``--polls`` on every channel (the round takes K times longer).

For each it reports the RMSE of the positions the daemon serves after the round (anchor-free,
after the best rigid alignment to the truth), the Cramér-Rao bound the estimator reports with
them (``info.crb_rms_m`` of the same solve, which follows the number of channels of every link),
the same bound at the true layout (``benchmarks.channels_bound.bound_at_truth``: the solve's
links and per-link sigma; the served bound sits at the estimate, and a worse estimate has a
larger bound, so only the bound at the truth is the geometry's own), and the round's duration in
simulated seconds from the request to the end of its last turn (the batch solve after it is the
host's, not the radio's), each the mean over ``--seeds`` networks (a seed draws another
shadowing). One daemon per seed runs every configuration, so they are compared on the same
network.

Run: ``python -m benchmarks.channels [--seeds 8] [--polls 8] [--time-scale 10] [--equal-polls-seeds N]``
"""

from __future__ import annotations

import argparse
import asyncio
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.channels_bound import bound_at_truth
from snapd.config import load_settings
from snapd.daemon.core import Daemon
from snapd.domain import RoundRequest, RoundState, Sample
from snapd.estimator import Measurements, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.store import Store

CHANNELS = (26, 11, 16, 21, 13, 18, 23, 15)
"""lab-2g4's home channel, then others spread over the band."""
COUNTS = (1, 2, 4, 8)

FAST_ENV = {
    "SNAPD_DISCOVERY__LISTEN_S": "0.4",
    "SNAPD_DISCOVERY__BACKOFF_MS": "300",
    "SNAPD_RELAY__ANSWER_TIMEOUT_S": "0.3",
    "SNAPD_RELAY__BROADCAST_WINDOW_S": "0.2",
    "SNAPD_SERIAL__ACK_TIMEOUT_S": "0.1",
    "SNAPD_ROUND__ACTIVE_DONE_MARGIN_S": "1.0",
    "SNAPD_ROUND__GIVE_UP": "0",
    "SNAPD_LOG__LEVEL": "warning",
}


def _round_samples(store: Store, round_id: int) -> list[Sample]:
    return list(store.iter_samples(round_id))


@dataclass(frozen=True)
class Result:
    seed: int
    budget: str
    channels: int
    rmse_m: float
    bound_m: float
    truth_bound_m: float
    round_s: float


async def one_seed(seed: int, polls: int, time_scale: float, equal_polls: bool) -> list[Result]:
    with tempfile.TemporaryDirectory(prefix="snapd-channels-") as state:
        settings = load_settings(
            None,
            env=FAST_ENV,
            overrides={
                "serial.url": f"sim://lab-2g4?time_scale={time_scale:g}&seed={seed}",
                "http.listen": "127.0.0.1:0",
                "store.state_dir": str(Path(state) / "state"),
            },
        )
        daemon = Daemon(settings)
        await daemon.start()
        try:
            assert daemon.sim is not None
            truth = daemon.sim.scenario.truth()
            async with asyncio.timeout(60):
                while len(daemon.rotation.nodes) < len(truth):  # noqa: ASYNC110 - discovery has no event
                    await asyncio.sleep(0.05)
            out: list[Result] = []
            plans = [("equal airtime", k, max(1, polls // k)) for k in COUNTS]
            if equal_polls:
                plans += [("equal polls per channel", k, polls) for k in COUNTS if k > 1]
            for budget, k, per_channel in plans:
                request = RoundRequest(polls=per_channel, channels=CHANNELS[:k])
                sim = daemon.sim
                assert sim is not None
                t_start = sim.now()
                started = await daemon.start_round(request)
                t_swept: float | None = None
                async with asyncio.timeout(900):
                    while not (now := await daemon.get_round(started.id)).state.final:
                        progress = now.progress
                        if (
                            t_swept is None
                            and progress.nodes_total
                            and progress.nodes_done == progress.nodes_total
                        ):
                            t_swept = sim.now()  # the last turn is over; the batch solve follows
                        await asyncio.sleep(0.02)
                done = await daemon.get_round(started.id)
                if done.state is not RoundState.COMPLETE:
                    raise RuntimeError(f"seed {seed}, {k} channels: round {done.state.value} ({done.reason})")
                served = await daemon.round_positions(started.id)
                xy = {n.id: (n.x, n.y) for n in served.nodes}
                ids = sorted(set(xy) & set(truth))
                rmse = aligned_rmse(np.array([xy[i] for i in ids]), np.array([truth[i] for i in ids]))
                # The bound the estimator reports with the same samples, calibration and options.
                samples = await daemon.store.call(_round_samples, started.id)
                solved = locate(
                    samples, daemon.tracker.calibration, options=daemon.tracker.settings.locate_options()
                )
                bound = float(solved.info.get("crb_rms_m", math.nan))
                calibration = daemon.tracker.calibration
                at_truth = bound_at_truth(Measurements.from_samples(samples, calibration), calibration, truth)
                seconds = (t_swept if t_swept is not None else sim.now()) - t_start
                out.append(Result(seed, budget, k, rmse, bound, at_truth, seconds))
                print(
                    f"seed {seed} {budget:24s} K={k}: rmse {rmse:.2f} m, bound {bound:.2f} m,"
                    f" at the truth {at_truth:.2f} m, round {seconds:.0f} s",
                    flush=True,
                )
            return out
        finally:
            await daemon.stop()


def table(results: list[Result]) -> str:
    lines = [
        "| budget | channels | served RMSE, mean (m) | median (m) | bound (m) | bound at truth (m)"
        " | round (sim s) | RMSE vs 1 channel | bound vs 1 | bound at truth vs 1 | RMSE change / truth bound change |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for budget in ("equal airtime", "equal polls per channel"):
        seeds = {r.seed for r in results if r.budget == budget}
        if not seeds:
            continue
        # each budget against one channel on the same networks
        base = [r for r in results if r.channels == 1 and r.seed in seeds]
        rmse1 = float(np.mean([r.rmse_m for r in base]))
        bound1 = float(np.mean([r.bound_m for r in base]))
        truth1 = float(np.mean([r.truth_bound_m for r in base]))
        for k in COUNTS:
            rows = [
                r for r in results if r.channels == k and r.seed in seeds and (r.budget == budget or k == 1)
            ]
            if not rows:
                continue
            rmse = float(np.mean([r.rmse_m for r in rows]))
            median = float(np.median([r.rmse_m for r in rows]))
            bound = float(np.mean([r.bound_m for r in rows]))
            at_truth = float(np.mean([r.truth_bound_m for r in rows]))
            seconds = float(np.mean([r.round_s for r in rows]))
            rmse_change, truth_change = rmse / rmse1 - 1, at_truth / truth1 - 1
            ratio = f"{rmse_change / truth_change:.2f}x" if k > 1 and truth_change != 0 else ""
            lines.append(
                f"| {budget} | {k} | {rmse:.2f} | {median:.2f} | {bound:.2f} | {at_truth:.2f} | {seconds:.0f} |"
                f" {100 * rmse_change:+.1f} % | {100 * (bound / bound1 - 1):+.1f} % |"
                f" {100 * truth_change:+.1f} % | {ratio} |"
            )
    return "\n".join(lines)


async def run(args: argparse.Namespace) -> None:
    results: list[Result] = []
    t0 = time.monotonic()
    for seed in range(1, args.seeds + 1):
        results += await one_seed(seed, args.polls, args.time_scale, seed <= args.equal_polls_seeds)
    print(table(results))
    print(
        f"{args.seeds} seeds, {args.polls} polls, time scale {args.time_scale:g}: {time.monotonic() - t0:.0f} s wall"
    )


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.channels", description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--polls", type=int, default=8, help="POLLs per peer in all (equal airtime)")
    parser.add_argument("--time-scale", type=float, default=10.0)
    parser.add_argument(
        "--equal-polls-seeds",
        type=int,
        default=None,
        help="run the equal-polls budget on this many seeds (default all)",
    )
    args = parser.parse_args()
    if args.seeds < 1 or args.polls < 1 or not args.time_scale > 0:
        parser.error("--seeds and --polls must be at least 1, --time-scale positive")
    if args.equal_polls_seeds is None:
        args.equal_polls_seeds = args.seeds
    asyncio.run(run(args))


if __name__ == "__main__":
    main()
