"""The peer as a whole process: what ``snapd locate`` does, done with GTSAM (benchmark only).

    python -m benchmarks.gtsam_locate MEASUREMENTS.csv CALIBRATION.toml OUT.json [--no-covariance]

Reads the measurements CSV, averages each pair in dB, inverts eq. 1 to ranges, starts from MDS-MAP
(snapd's, landmark MDS above 1500 nodes: the same start snapd uses), runs Levenberg-Marquardt with
one range factor per pair (sigma proportional to distance, Huber kernel) and writes positions with
per-node 2x2 covariances (``gtsam.Marginals``) as positions JSON. Prints the phase times to stderr.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time

# The same as `snapd locate` (snapd/cli/main.py): one OpenBLAS thread for the numpy parts shared with
# snapd (reading, the MDS-MAP start); GTSAM's own linear algebra (Eigen, TBB) is not affected.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from snapd.estimator import Measurements
from snapd.estimator.starts import PairRanges, mds_map
from snapd.formats import read_calibration_toml, read_measurements_csv


def main(argv: list[str]) -> int:
    import gtsam

    if len(argv) < 3:
        sys.stderr.write(__doc__ or "")
        return 2
    with_cov = "--no-covariance" not in argv
    t0 = time.perf_counter()
    cal = read_calibration_toml(argv[1])
    meas = Measurements.from_samples(read_measurements_csv(argv[0]), cal)
    n = meas.n_nodes
    i = np.minimum(meas.tx, meas.rx)
    j = np.maximum(meas.tx, meas.rx)
    key = i.astype(np.int64) * n + j
    uniq, inv = np.unique(key, return_inverse=True)
    mean = np.bincount(inv, weights=meas.rssi) / np.bincount(inv)
    d = 10.0 ** ((mean - cal.c) / cal.a)
    pi, pj = (uniq // n).astype(np.intp), (uniq % n).astype(np.intp)
    sigma = d * cal.sigma_db * math.log(10.0) / abs(cal.a)
    t_read = time.perf_counter()
    start = mds_map(PairRanges(n, pi, pj, d))
    t_start = time.perf_counter()
    graph = gtsam.NonlinearFactorGraph()
    huber = gtsam.noiseModel.mEstimator.Huber.Create(1.345)
    for a, b, dist, s in zip(pi, pj, d, sigma, strict=True):
        noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Isotropic.Sigma(1, float(s)))
        graph.add(gtsam.RangeFactor2(int(a), int(b), float(dist), noise))
    values = gtsam.Values()
    weak = gtsam.noiseModel.Isotropic.Sigma(2, 1000.0)
    for k in range(n):
        p = gtsam.Point2(float(start[k, 0]), float(start[k, 1]))
        values.insert(k, p)
        # A weak prior on every node: the anchor-free gauge, and sensors with too few links.
        graph.add(gtsam.PriorFactorPoint2(k, p, weak))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    t_solve = time.perf_counter()
    nodes = []
    marginals = gtsam.Marginals(graph, result) if with_cov else None
    for k in range(n):
        p = result.atPoint2(k)
        cov = marginals.marginalCovariance(k).tolist() if marginals is not None else [[0.0, 0.0], [0.0, 0.0]]
        nodes.append({"id": int(meas.node_ids[k]), "x": float(p[0]), "y": float(p[1]), "cov": cov})
    t_cov = time.perf_counter()
    with open(argv[2], "w", encoding="utf-8") as out:
        json.dump({"frame": "relative", "stage": "final", "nodes": nodes}, out)
    t_end = time.perf_counter()
    sys.stderr.write(
        f"read {t_read - t0:.2f} s, start {t_start - t_read:.2f} s, LM {t_solve - t_start:.2f} s, "
        f"covariances {t_cov - t_solve:.2f} s, write {t_end - t_cov:.2f} s\n"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
