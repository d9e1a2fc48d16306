"""snapd beside its peers on the real 44-node office data (Patwari et al. 2003), in one run.

    python -m benchmarks.peers [DATA_DIR]      # default ../shared/data/patwari44

Anchor-free: RMSE after the best rigid alignment (with reflection) to the true positions. With the
4 corner devices (1, 11, 36, 44) as anchors: absolute RMSE of the other 40. Every method gets the
same ranges / RSSI and the same calibration, once with the paper's (n_p 2.3, P0 -37.69 dBm,
sigma 3.92 dB) and once with a free least-squares fit of the data. Peers: classical MDS,
scikit-learn SMACOF (started from classical MDS), GTSAM Levenberg-Marquardt with range factors of
sigma proportional to distance, with and without a Huber kernel (started from classical MDS),
GTSAM with the anchors as priors. snapd: ``locate`` (batch) and the recursive estimator fed the
file's rows three at a time. Needs the ``bench`` extra (gtsam, scikit-learn); skips cleanly
without the data.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from benchmarks import bench_extra
from benchmarks.shared_data import PATWARI44
from snapd.domain import Sample
from snapd.estimator import (
    Calibration,
    LocateOptions,
    RecursiveEstimator,
    RecursiveOptions,
    fit_calibration,
    locate,
)
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.starts import classical_mds
from snapd.estimator.uncertainty import fisher_information, node_covariances, relative_bound
from snapd.formats import read_measurements_csv, read_positions_csv

DATA = PATWARI44
CORNERS = (1, 11, 36, 44)
PAPER = Calibration(unit="dbm", a=-23.0, b=1.0, c=-37.69, sigma_db=3.92)


def pair_ranges(samples: list[Sample], ids: list[int], cal: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """(D, sigma): full matrices of eq. 1-inverted ranges and their std (proportional to d)."""
    index = {i: k for k, i in enumerate(ids)}
    n = len(ids)
    logd_sum = np.zeros((n, n))
    count = np.zeros((n, n))
    for s in samples:
        i, j = index[s.tx], index[s.rx]
        v = (s.rssi - cal.c) / cal.a
        for a, b in ((i, j), (j, i)):
            logd_sum[a, b] += v
            count[a, b] += 1
    D = np.where(count > 0, 10.0 ** (logd_sum / np.maximum(count, 1)), 0.0)
    sigma = D * cal.sigma_db * math.log(10.0) / abs(cal.a)
    return D, sigma


def gtsam_lm(
    D: np.ndarray,
    sigma: np.ndarray,
    start: np.ndarray,
    *,
    huber: bool,
    anchors: dict[int, tuple[float, float]] | None = None,
) -> np.ndarray:
    """GTSAM LM on Point2 variables with one range factor per pair (index space)."""
    import gtsam

    n = D.shape[0]
    graph = gtsam.NonlinearFactorGraph()
    for i in range(n):
        for j in range(i + 1, n):
            if D[i, j] <= 0.0:
                continue
            base = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma[i, j]))
            noise = (
                gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), base)
                if huber
                else base
            )
            graph.add(gtsam.RangeFactor2(i, j, float(D[i, j]), noise))
    values = gtsam.Values()
    for i in range(n):
        values.insert(i, gtsam.Point2(float(start[i, 0]), float(start[i, 1])))
    if anchors:
        tight = gtsam.noiseModel.Isotropic.Sigma(2, 0.01)
        for i, xy in anchors.items():
            graph.add(gtsam.PriorFactorPoint2(i, gtsam.Point2(*xy), tight))
    else:
        # The gauge (translation, rotation) is free: LM's damping copes, a weak prior on every node
        # (1 km) keeps the system non-singular without pulling on the layout.
        weak = gtsam.noiseModel.Isotropic.Sigma(2, 1000.0)
        for i in range(n):
            graph.add(gtsam.PriorFactorPoint2(i, gtsam.Point2(float(start[i, 0]), float(start[i, 1])), weak))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(200)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    return np.array([result.atPoint2(i) for i in range(n)])


def smacof(D: np.ndarray, start: np.ndarray) -> np.ndarray:
    from sklearn.manifold import smacof as sk_smacof

    out = sk_smacof(D, n_components=2, init=start, n_init=1, metric=True, max_iter=3000, eps=1e-9)
    return np.asarray(out[0])


def recursive(
    samples: list[Sample], cal: Calibration, anchors: dict[int, tuple[float, float]] | None = None
) -> dict[int, tuple[float, float]]:
    """The daemon's estimator fed the rows three at a time (one value per pair: no fast fading)."""
    est = RecursiveEstimator(cal, anchors=anchors, options=RecursiveOptions(sigma_fast_db=0.0))
    for k in range(0, len(samples), 3):
        est.update(samples[k : k + 3])
    est.relinearize()
    return est.positions().xy()


def absolute_rmse(est: dict[int, tuple[float, float]], truth: dict[int, tuple[float, float]]) -> float:
    others = [i for i in truth if i not in CORNERS]
    err = [math.dist(est[i], truth[i]) for i in others]
    return float(np.sqrt(np.mean(np.square(err))))


T = TypeVar("T")


def timed(fn: Callable[..., T], *args: Any, **kwargs: Any) -> tuple[T, float]:
    t = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t


def run(folder: Path) -> list[tuple[str, str, float, float]]:
    samples = read_measurements_csv(folder / "measurements.csv")
    truth = read_positions_csv(folder / "positions.csv")
    ids = sorted(truth)
    T_xy = np.array([truth[i] for i in ids])
    index = {i: k for k, i in enumerate(ids)}
    anchors = {i: truth[i] for i in CORNERS}
    anchor_idx = {index[i]: xy for i, xy in anchors.items()}
    free_fit = fit_calibration(samples, truth, robust=False).calibration
    rows: list[tuple[str, str, float, float]] = []
    for label, cal in (("paper", PAPER), ("free fit", free_fit)):
        D, sigma = pair_ranges(samples, ids, cal)
        mds, t = timed(classical_mds, D)
        rows.append(("classical MDS", label, aligned_rmse(mds, T_xy), t))
        sm, t = timed(smacof, D, mds)
        rows.append(("SMACOF (scikit-learn, from MDS)", label, aligned_rmse(sm, T_xy), t))
        for huber in (False, True):
            g, t = timed(gtsam_lm, D, sigma, mds, huber=huber)
            name = "GTSAM LM, range factors sigma ~ d" + (" + Huber" if huber else "")
            rows.append((name, label, aligned_rmse(g, T_xy), t))
        p, t = timed(locate, samples, cal)
        rows.append(("snapd locate (default)", label, aligned_rmse(_arr(p.xy(), ids), T_xy), t))
        p, t = timed(locate, samples, cal, options=LocateOptions(offsets="off"))
        rows.append(("snapd locate, offsets off", label, aligned_rmse(_arr(p.xy(), ids), T_xy), t))
        p, t = timed(locate, samples, cal, options=LocateOptions(shadowing="power"))
        rows.append(
            ("snapd locate, slope on received power", label, aligned_rmse(_arr(p.xy(), ids), T_xy), t)
        )
        r, t = timed(recursive, samples, cal)
        rows.append(("snapd recursive (3 rows/update)", label, aligned_rmse(_arr(r, ids), T_xy), t))
        ii, jj = np.triu_indices(len(ids), 1)
        F = fisher_information(T_xy, ii.astype(np.intp), jj.astype(np.intp), cal.a, cal.sigma_db)
        rows.append(
            ("relative Cramer-Rao bound", label, float(np.sqrt(np.mean(relative_bound(F) ** 2))), 0.0)
        )
        # With the four corner devices as anchors (absolute frame, the other 40 scored).
        g, t = timed(gtsam_lm, D, sigma, mds, huber=False, anchors=anchor_idx)
        rows.append(("anchors: GTSAM, anchors as priors", label, absolute_rmse(_dict(g, ids), truth), t))
        p, t = timed(locate, samples, cal, anchors=anchors)
        rows.append(("anchors: snapd locate", label, absolute_rmse(p.xy(), truth), t))
        r, t = timed(recursive, samples, cal, anchors)
        rows.append(("anchors: snapd recursive", label, absolute_rmse(r, truth), t))
        p, t = timed(locate, samples, cal, anchors=anchors, options=LocateOptions(shadowing="power"))
        rows.append(("anchors: snapd, slope on received power", label, absolute_rmse(p.xy(), truth), t))
        fixed = [c for a in CORNERS for c in (2 * index[a], 2 * index[a] + 1)]
        C = node_covariances(F, fixed)
        others = [index[i] for i in ids if i not in CORNERS]
        bound = float(np.sqrt(np.mean(C[others, 0, 0] + C[others, 1, 1])))
        rows.append(("anchors: Cramer-Rao bound", label, bound, 0.0))
    return rows


def _arr(xy: dict[int, tuple[float, float]], ids: list[int]) -> np.ndarray:
    return np.array([xy[i] for i in ids])


def _dict(arr: np.ndarray, ids: list[int]) -> dict[int, tuple[float, float]]:
    return {i: (float(arr[k, 0]), float(arr[k, 1])) for k, i in enumerate(ids)}


def main(argv: list[str]) -> int:
    folder = Path(argv[0]) if argv else DATA
    if not (folder / "measurements.csv").is_file():
        print(f"skipped: no data set at {folder}")
        return 0
    if bench_extra.missing("gtsam", "sklearn"):
        return 0
    rows = run(folder)
    print(f"{'method':44s} {'calibration':12s} {'RMSE m':>8s} {'time s':>8s}")
    for name, label, rmse, t in rows:
        print(f"{name:44s} {label:12s} {rmse:8.2f} {t:8.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
