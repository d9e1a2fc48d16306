"""Sensors localized live by the end of a round, against the batch solve and the truth.

    python -m benchmarks.recursive_admission [N ...] [--seeds 4,5] [--before]

A daemon-like stream (``benchmarks.synthetic.make_network(N, degree=10, seed)``, three exchanges to
a report, one sensor active at a time polling all its neighbours, in round order) fed to
``RecursiveEstimator(calibration)`` with the default options (``--before``: ``groups=False``, the
paper's trilateration order only). At the end of the round it prints how many sensors the stream
serves as localizable and how many the batch ``locate`` on the same samples does, the aligned RMSE
(best rigid fit to the truth, reflection allowed) and the largest error of each over its own
localizable sensors and of both over the sensors both localize, and the stream's per-report time
(CPU clock: mean, the slowest report, the total).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping

import numpy as np

from benchmarks.synthetic import make_network, reports
from snapd.estimator import RecursiveEstimator, RecursiveOptions, locate
from snapd.estimator.coordinates import procrustes

Truth = Mapping[int, tuple[float, float]]


def errors(xy: Mapping[int, tuple[float, float]], truth: Truth) -> tuple[float, float]:
    """Aligned RMSE (best rigid fit to the truth, reflection allowed) and the largest error, m."""
    ids = sorted(xy)
    if len(ids) < 3:
        return float("nan"), float("nan")
    a = np.array([xy[i] for i in ids], dtype=np.float64)
    b = np.array([truth[i] for i in ids], dtype=np.float64)
    e = np.hypot(*(procrustes(a, b).apply(a) - b).T)
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def _fmt(xy: Mapping[int, tuple[float, float]], truth: Truth) -> str:
    rmse, worst = errors(xy, truth)
    return f"RMSE {rmse:6.2f} m (worst {worst:6.1f})"


def run(n: int, seed: int, *, groups: bool) -> str:
    net = make_network(n, degree=10.0, seed=seed)
    stream = list(reports(net))
    est = RecursiveEstimator(net.calibration, options=RecursiveOptions(groups=groups))
    times = []
    for batch in stream:
        t0 = time.process_time()
        est.update(batch)
        times.append(time.process_time() - t0)
    live = {p.id: (p.x, p.y) for p in est.positions().nodes if p.localizable}
    samples = [s for b in stream for s in b]
    batch_p = locate(samples, net.calibration)
    bat = {p.id: (p.x, p.y) for p in batch_p.nodes if p.localizable}
    both = {i: live[i] for i in live if i in bat}
    t = np.array(times) * 1e3
    truth = net.positions
    return (
        f"N {n:4d} seed {seed}: {len(stream)} reports; live {len(live):4d} localizable, {_fmt(live, truth)}; "
        f"batch {len(bat):4d}, {_fmt(bat, truth)}; over the {len(both)} both localize: live "
        f"{_fmt(both, truth)}, batch {_fmt({i: bat[i] for i in both}, truth)}; "
        f"per report {t.mean():.2f} ms mean, {t.max():.0f} ms slowest, {t.sum() / 1e3:.1f} s total"
    )


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.recursive_admission", description=(__doc__ or "").splitlines()[0]
    )
    parser.add_argument("sizes", nargs="*", type=int, metavar="N", help="network sizes (default 40 100 160)")
    parser.add_argument(
        "--seeds",
        type=lambda v: [int(s) for s in v.split(",")],
        default=[4, 5],
        help="comma-separated (default 4,5)",
    )
    parser.add_argument(
        "--before", action="store_true", help="groups=False: the paper's trilateration order only"
    )
    args = parser.parse_args(argv)
    groups = not args.before
    for n in args.sizes or [40, 100, 160]:
        for seed in args.seeds:
            print(("before " if not groups else "") + run(n, seed, groups=groups), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
