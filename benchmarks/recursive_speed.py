"""Speed of the recursive estimator per RSSI_REPORT (three exchanges), beside GTSAM iSAM2.

    python -m benchmarks.recursive_speed [--n-small 50] [--n-large 1000]

Small network (all pairs, one round as the daemon streams it): snapd's ``RecursiveEstimator``
with its defaults (iterated updates, bootstrap, admissions and the periodic relinearization all
inside the timed calls) and GTSAM iSAM2 fed the same reports (one range factor per exchange with
sigma proportional to distance, new sensors inserted at their true position plus 1 m of noise
with a weak prior: a start more favourable than snapd's own). Large network (degree about 12):
the per-report update at full state size (started from the truth plus 1 m of noise, so that every
sensor is in the state), one relinearization timed on its own (one per max(20, 2n) reports), and the amortized cost beside the
report rate of the serial link.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from benchmarks.synthetic import Network, make_network, reports
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.streaming import RecursiveEstimator, RecursiveOptions

# RSSI_REPORT with 3 exchanges on the wire (PROTOCOL.md): 0x7E, protocol + dispatch bytes, the
# 7-byte AM header, 4 + 3 x 8 payload bytes, CRC, 0x7E = 41 bytes, 10 bits each at 57600 baud.
REPORT_BYTES = 1 + 2 + 7 + 28 + 2 + 1
LINE_REPORTS_PER_S = 57600 / 10 / REPORT_BYTES
# What a round produces at the power-up settings: one exchange per 100 ms poll interval.
PROTOCOL_REPORTS_PER_S = 1.0 / (3 * 0.100)


def _rmse(xy: dict[int, tuple[float, float]], net: Network) -> float:
    ids = sorted(net.positions)
    return aligned_rmse(np.array([xy[i] for i in ids]), np.array([net.positions[i] for i in ids]))


def snapd_stream(net: Network) -> tuple[list[float], float]:
    est = RecursiveEstimator(net.calibration)
    times = []
    for report in reports(net):
        t = time.perf_counter()
        est.update(report)
        if est.P is not None:
            times.append(time.perf_counter() - t)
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
        t = time.perf_counter()
        isam.update(graph, values)
        times.append(time.perf_counter() - t)
    est = isam.calculateEstimate()
    return times, _rmse({i: tuple(est.atPoint2(i)) for i in net.positions}, net)  # type: ignore[misc]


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
        t = time.perf_counter()
        est.update(report)
        times.append(time.perf_counter() - t)
    t = time.perf_counter()
    est.relinearize(restart=False)
    relin = time.perf_counter() - t
    t = time.perf_counter()
    est.relinearize(restart=True)
    restart = time.perf_counter() - t
    per = statistics.mean(times)
    amortized = per + relin / max(RecursiveOptions().relinearize_every, 2 * n)
    print(
        f"N = {n} (degree {net.degree:.1f}, state {est.x.shape[0]}): update per report mean {per * 1e3:.2f} ms, "
        f"median {statistics.median(times) * 1e3:.2f} ms; one relinearization {relin:.2f} s "
        f"({restart:.2f} s with the MDS restart, done once per 25 % more links); "
        f"amortized {amortized * 1e3:.2f} ms = {1.0 / amortized:.0f} reports/s"
    )
    print(
        f"  vs the serial line's ceiling {LINE_REPORTS_PER_S:.0f} reports/s: {1.0 / amortized / LINE_REPORTS_PER_S:.1f}x; "
        f"vs a round at the power-up poll interval {PROTOCOL_REPORTS_PER_S:.1f} reports/s: "
        f"{1.0 / amortized / PROTOCOL_REPORTS_PER_S:.0f}x"
    )


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--n-small", type=int, default=50)
    parser.add_argument("--n-large", type=int, default=1000)
    args = parser.parse_args()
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
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
