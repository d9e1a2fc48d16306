"""Speed of the recursive estimator per RSSI_REPORT (three exchanges), beside GTSAM iSAM2.

    python -m benchmarks.recursive_speed [--n-small 50] [--n-large 1000]
    python -m benchmarks.recursive_speed --blas-threads 1 --clock cpu --full-round 1000

Small network (all pairs, one round as the daemon streams it): snapd's ``RecursiveEstimator``
with its defaults (iterated updates, bootstrap, admissions and the periodic relinearization all
inside the timed calls) and GTSAM iSAM2 fed the same reports (one range factor per exchange with
sigma proportional to distance, new sensors inserted at their true position plus 1 m of noise
with a weak prior: a start more favourable than snapd's own). Large network (degree about 12):
the per-report update at full state size (started from the truth plus 1 m of noise, so that every
sensor is in the state), one relinearization of the mean timed on its own (one per max(20, 2n)
reports) and one that also rebuilds the covariance (one per max(20, 2n, n^2 / 125) reports), and
the amortized cost beside the report rate of the serial link.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import statistics
import time
from collections.abc import Iterator

import numpy as np

from benchmarks.synthetic import Network, make_network, reports
from snapd.estimator import RecursiveEstimator, RecursiveOptions
from snapd.estimator.coordinates import aligned_rmse

# RSSI_REPORT with 3 exchanges on the wire (docs/protocol.md): 0x7E, protocol + dispatch bytes, the
# 7-byte AM header, 4 + 3 x 8 payload bytes, CRC, 0x7E = 41 bytes, 10 bits each at 57600 baud.
REPORT_BYTES = 1 + 2 + 7 + 28 + 2 + 1
LINE_REPORTS_PER_S = 57600 / 10 / REPORT_BYTES
# What a round produces at the power-up settings: one exchange per 100 ms poll interval.
PROTOCOL_REPORTS_PER_S = 1.0 / (3 * 0.100)


_CLOCK = {"wall": time.perf_counter, "cpu": time.process_time}
clock = time.perf_counter


def _rmse(xy: dict[int, tuple[float, float]], net: Network) -> float:
    ids = sorted(net.positions)
    return aligned_rmse(np.array([xy[i] for i in ids]), np.array([net.positions[i] for i in ids]))


def snapd_stream(net: Network) -> tuple[list[float], float]:
    est = RecursiveEstimator(net.calibration)
    times = []
    for report in reports(net):
        t = clock()
        est.update(report)
        if est.P is not None:
            times.append(clock() - t)
    return times, _rmse(est.positions().xy(), net)


def isam2_stream(net: Network, seed: int = 0) -> tuple[list[float], float]:
    import gtsam

    rng = np.random.default_rng(seed)
    cal = net.calibration
    isam = gtsam.ISAM2(gtsam.ISAM2Params())
    known: set[int] = set()
    weak = gtsam.noiseModel.Isotropic.Sigma(2, 10.0)
    times = []
    for report in reports(net):
        graph = gtsam.NonlinearFactorGraph()
        values = gtsam.Values()
        for k in range(0, len(report), 2):
            a, b = report[k], report[k + 1]
            mean = 0.5 * (a.rssi + b.rssi)
            d = 10.0 ** ((mean - cal.c) / cal.a)
            sigma = d * cal.sigma_db * math.log(10.0) / abs(cal.a)
            for node in (a.tx, a.rx):
                if node not in known:
                    guess = np.array(net.positions[node]) + rng.normal(0.0, 1.0, 2)
                    p = gtsam.Point2(float(guess[0]), float(guess[1]))
                    values.insert(node, p)
                    graph.add(gtsam.PriorFactorPoint2(node, p, weak))
                    known.add(node)
            graph.add(
                gtsam.RangeFactor2(a.tx, a.rx, float(d), gtsam.noiseModel.Isotropic.Sigma(1, float(sigma)))
            )
        t = clock()
        isam.update(graph, values)
        times.append(clock() - t)
    est = isam.calculateEstimate()
    return times, _rmse({i: tuple(est.atPoint2(i)) for i in net.positions}, net)


def large(n: int) -> None:
    net = make_network(n, degree=12.0, seed=n)
    rng = np.random.default_rng(1)
    start = {
        i: (x + float(rng.normal(0, 1)), y + float(rng.normal(0, 1))) for i, (x, y) in net.positions.items()
    }
    opts = RecursiveOptions(relinearize_every=0)
    est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, options=opts)
    stream = list(reports(net))[:400]
    times = []
    for report in stream:
        t = clock()
        est.update(report)
        times.append(clock() - t)
    t = clock()
    est.relinearize(restart=False, covariance=False)
    relin = clock() - t
    t = clock()
    est.relinearize(restart=False, covariance=True)
    rebuild = clock() - t
    t = clock()
    est.relinearize(restart=True, covariance=False)
    restart = clock() - t
    per = statistics.mean(times)
    every = max(RecursiveOptions().relinearize_every, 2 * n)
    rebuild_every = est._rebuild_every()
    # Each relinearization re-solves the mean; every rebuild_every reports one also rebuilds the
    # covariance (the rebuild's time includes its own re-solve).
    amortized = per + relin / every + max(rebuild - relin, 0.0) / rebuild_every
    print(
        f"N = {n} (degree {net.degree:.1f}, state {est.x.shape[0]}): update per report mean {per * 1e3:.2f} ms, "
        f"median {statistics.median(times) * 1e3:.2f} ms; one relinearization of the mean {relin:.2f} s "
        f"(every {every} reports; {restart:.2f} s with the MDS restart, done once per 25 % more links), "
        f"with the covariance rebuilt {rebuild:.2f} s (every {rebuild_every} reports); "
        f"amortized {amortized * 1e3:.2f} ms = {1.0 / amortized:.0f} reports/s"
    )
    print(
        f"  vs the serial line's ceiling {LINE_REPORTS_PER_S:.0f} reports/s: {1.0 / amortized / LINE_REPORTS_PER_S:.1f}x; "
        f"vs a round at the power-up poll interval {PROTOCOL_REPORTS_PER_S:.1f} reports/s: "
        f"{1.0 / amortized / PROTOCOL_REPORTS_PER_S:.0f}x"
    )


def full_round(n: int) -> None:
    """A whole round streamed from nothing (bootstrap, admissions, relinearizations), beside the batch."""
    from snapd.estimator import locate

    net = make_network(n, degree=12.0, seed=n, sigma_db=2.3)
    stream = list(reports(net))
    est = RecursiveEstimator(net.calibration)
    t = clock()
    for report in stream:
        est.update(report)
    elapsed = clock() - t
    t = clock()
    batch = locate(net.samples, net.calibration)
    batch_s = clock() - t
    ids = sorted(est.ids)
    truth = np.array([net.positions[i] for i in ids])
    streamed = est.positions().xy()
    batch_xy = batch.xy()
    print(
        f"N = {n} round from nothing (degree {net.degree:.1f}, sigma 2.3 dB, {len(stream)} reports): "
        f"{elapsed / len(stream) * 1e3:.2f} ms per report with every admission and relinearization, "
        f"{len(est.ids)} localized, {est.relinearizations} relinearizations; RMSE of those "
        f"{aligned_rmse(np.array([streamed[i] for i in ids]), truth):.2f} m, batch locate "
        f"{aligned_rmse(np.array([batch_xy[i] for i in ids]), truth):.2f} m ({batch_s:.1f} s)"
    )


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n-small", type=int, default=50)
    parser.add_argument("--n-large", type=int, default=1000)
    parser.add_argument(
        "--blas-threads",
        type=int,
        default=None,
        help="limit the BLAS thread pools (threadpoolctl, from the bench extra): on a loaded machine "
        "OpenBLAS's threads wait for each other and small products take 100x longer",
    )
    parser.add_argument(
        "--clock",
        choices=tuple(_CLOCK),
        default="wall",
        help="cpu: process time (all threads' CPU), steadier than wall time on a loaded machine",
    )
    parser.add_argument(
        "--full-round", type=int, default=0, help="also stream a whole round of N from nothing"
    )
    args = parser.parse_args()
    global clock
    clock = _CLOCK[args.clock]
    with blas_threads(args.blas_threads):
        run(args.n_small, args.n_large)
        if args.full_round:
            full_round(args.full_round)
    return 0


@contextlib.contextmanager
def blas_threads(limit: int | None) -> Iterator[None]:
    """The BLAS thread pools limited to ``limit`` threads (unchanged for None)."""
    if limit is None:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=limit, user_api="blas"):
        yield


def run(n_small: int, n_large: int) -> None:
    args = argparse.Namespace(n_small=n_small, n_large=n_large)
    net = make_network(args.n_small, seed=args.n_small, sigma_db=3.92)
    s_times, s_rmse = snapd_stream(net)
    print(f"N = {args.n_small}, all pairs, {len(s_times)} reports after the bootstrap:")
    print(
        f"  snapd recursive: mean {statistics.mean(s_times) * 1e3:.2f} ms, median "
        f"{statistics.median(s_times) * 1e3:.2f} ms per report; RMSE {s_rmse:.2f} m"
    )
    try:
        i_times, i_rmse = isam2_stream(net)
        print(
            f"  GTSAM iSAM2:     mean {statistics.mean(i_times) * 1e3:.2f} ms, median "
            f"{statistics.median(i_times) * 1e3:.2f} ms per report; RMSE {i_rmse:.2f} m"
        )
    except ImportError:
        print("  GTSAM iSAM2: skipped (pip install -e '.[bench]')")
    large(args.n_large)


if __name__ == "__main__":
    raise SystemExit(main())
