"""snapd's defaults beside its peers on every real data set and on channels that depart from the model.

    python -m benchmarks.suite [--seeds K] [--only NAME ...]

One table, all of it from one run: for each data set, anchor-free RMSE after the best rigid
alignment (with reflection) and, with four corner sensors as anchors, the absolute RMSE of the
others; beside snapd's default ``locate``: GTSAM Levenberg-Marquardt with range factors of sigma
proportional to distance (with and without a Huber kernel, from classical MDS), scikit-learn SMACOF
(from classical MDS) and the Cramer-Rao bound of the handed calibration at the truth.

Data sets (each method gets the same samples and the same calibration):

- patwari44: Patwari's 44-node office, the paper's calibration (n_p 2.3, P0 -37.69 dBm, 3.92 dB).
- utah-rti28: 28 nodes on the ring of a 6.4 m square (outdoors), the calibration fitted on the
  truth (least squares, every link).
- simulated, 30 sensors all pairs in a 16 x 16 m square, n_p 2.3, sigma 3.9 dB (sigma/n_p 1.7),
  the generating calibration handed over, ``--seeds`` draws each (default 3), departing from the
  model's independent log-normal shadowing in one way each:
  ``heavy-tails`` (Student t, 3 degrees of freedom, scaled to the same std),
  ``antenna`` (each sensor's antenna gain a cardioid of 4 dB peak to peak, random orientation,
  on transmit and receive), ``correlated`` (half the variance from a smooth spatial field averaged
  along the link, correlation length about 4 m), ``walls`` (8 random walls of 6 dB each; blocked
  links only lose power).

The real sets are read from ../shared/data (``SNAPD_SHARED_DATA``) and skipped when absent.
Needs the ``bench`` extra (gtsam, scikit-learn).
"""

from __future__ import annotations

import argparse
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from benchmarks import bench_extra
from benchmarks.peers import PAPER, gtsam_lm, pair_ranges, smacof
from benchmarks.shared_data import shared_data
from snapd.domain import Sample
from snapd.estimator import Calibration, LocateOptions, fit_calibration, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.starts import classical_mds
from snapd.estimator.uncertainty import fisher_information, node_covariances, relative_bound
from snapd.formats import read_measurements_csv, read_positions_csv

N_SIM = 30
SIDE_M = 16.0
N_P = 2.3
SIGMA_DB = 3.9
C_DB = -40.0
SAMPLES_PER_DIRECTION = 5
SIGMA_FAST_DB = 1.5


@dataclass(frozen=True, slots=True)
class DataSet:
    name: str
    samples: list[Sample]
    truth: dict[int, tuple[float, float]]
    calibration: Calibration
    corners: tuple[int, ...]


def _corners(truth: dict[int, tuple[float, float]]) -> tuple[int, ...]:
    """The sensor nearest each corner of the bounding box."""
    ids = sorted(truth)
    xy = np.array([truth[i] for i in ids])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    out: list[int] = []
    for cx, cy in ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])):
        k = int(np.argmin(np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)))
        if ids[k] not in out:
            out.append(ids[k])
    return tuple(out)


def _segments_cross(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    def orient(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> float:
        return float((v[0] - u[0]) * (w[1] - u[1]) - (v[1] - u[1]) * (w[0] - u[0]))

    return orient(p, q, a) * orient(p, q, b) < 0.0 and orient(a, b, p) * orient(a, b, q) < 0.0


def simulated(kind: str, seed: int) -> DataSet:
    """One simulated network whose channel departs from the model as ``kind`` says."""
    rng = np.random.default_rng(7919 * seed + len(kind))
    xy = rng.uniform(0.0, SIDE_M, (N_SIM, 2))
    i, j = np.triu_indices(N_SIM, 1)
    d = np.maximum(np.hypot(*(xy[i] - xy[j]).T), 0.3)
    extra_ij = np.zeros(d.shape[0])  # added to both directions
    if kind == "heavy-tails":
        t = rng.standard_t(3, d.shape[0])
        shadow = SIGMA_DB * t / math.sqrt(3.0)  # Student t(3) has variance 3
    elif kind == "correlated":
        centres = rng.uniform(-4.0, SIDE_M + 4.0, (40, 2))
        amp = rng.normal(0.0, 1.0, 40)
        s = np.linspace(0.0, 1.0, 12)[:, None, None]
        pts = xy[i][None] * (1 - s) + xy[j][None] * s  # (12, m, 2)
        bumps = np.exp(-((pts[..., None, :] - centres) ** 2).sum(axis=-1) / (2 * 4.0**2))
        field = (bumps * amp).sum(axis=-1).mean(axis=0)
        field *= SIGMA_DB * math.sqrt(0.5) / max(float(field.std()), 1e-9)
        shadow = field + rng.normal(0.0, SIGMA_DB * math.sqrt(0.5), d.shape[0])
    else:
        shadow = rng.normal(0.0, SIGMA_DB, d.shape[0])
    if kind == "antenna":
        phi = rng.uniform(0.0, 2 * math.pi, N_SIM)
        ang = np.arctan2(*(xy[j] - xy[i]).T[::-1])  # direction i -> j

        def gain(node: np.ndarray, theta: np.ndarray) -> np.ndarray:
            return np.asarray(2.0 * np.cos(theta - phi[node]))

        # Reciprocal: i -> j and j -> i see the same two gains.
        extra_ij += gain(i, ang) + gain(j, ang + math.pi)
    if kind == "walls":
        walls = [(rng.uniform(0.0, SIDE_M, 2), rng.uniform(0.0, SIDE_M, 2)) for _ in range(8)]
        for k in range(d.shape[0]):
            extra_ij[k] = -6.0 * sum(_segments_cross(xy[i[k]], xy[j[k]], a, b) for a, b in walls)
    mean = C_DB - 10.0 * N_P * np.log10(d) + shadow + extra_ij
    samples: list[Sample] = []
    for k in range(d.shape[0]):
        for tx, rx in ((i[k], j[k]), (j[k], i[k])):
            for seq in range(SAMPLES_PER_DIRECTION):
                rssi = mean[k] + float(rng.normal(0.0, SIGMA_FAST_DB))
                samples.append(Sample(tx=int(tx) + 1, rx=int(rx) + 1, rssi=rssi, seq=seq, round=int(tx) + 1))
    truth = {k + 1: (float(xy[k, 0]), float(xy[k, 1])) for k in range(N_SIM)}
    cal = Calibration(unit="dbm", a=-10.0 * N_P, b=1.0, c=C_DB, sigma_db=SIGMA_DB)
    return DataSet(f"sim {kind} #{seed}", samples, truth, cal, _corners(truth))


def _same(ds: DataSet) -> DataSet:
    return ds


def real_sets() -> list[DataSet]:
    out: list[DataSet] = []
    root = shared_data()
    folder = root / "patwari44"
    if (folder / "measurements.csv").is_file():
        truth = read_positions_csv(folder / "positions.csv")
        out.append(
            DataSet(
                "patwari44", read_measurements_csv(folder / "measurements.csv"), truth, PAPER, (1, 11, 36, 44)
            )
        )
    folder = root / "utah-rti28"
    if (folder / "measurements.csv").is_file():
        samples = read_measurements_csv(folder / "measurements.csv")
        truth = read_positions_csv(folder / "positions.csv")
        cal = fit_calibration(samples, truth, robust=False).calibration
        out.append(DataSet("utah-rti28", samples, truth, cal, (1, 8, 15, 22)))
    return out


def _absolute(
    est: dict[int, tuple[float, float]], truth: dict[int, tuple[float, float]], corners: Sequence[int]
) -> float:
    err = [math.dist(est[i], truth[i]) ** 2 for i in truth if i not in corners]
    return math.sqrt(float(np.mean(err)))


def evaluate(ds: DataSet) -> dict[str, float]:
    """Every method's anchor-free and anchored RMSE on one data set (keys ``free:*``, ``anch:*``)."""
    ids = sorted(ds.truth)
    T = np.array([ds.truth[i] for i in ids])
    index = {i: k for k, i in enumerate(ids)}
    D, sigma = pair_ranges(ds.samples, ids, ds.calibration)
    mds = classical_mds(D)
    anchors = {i: ds.truth[i] for i in ds.corners}
    anchor_idx = {index[i]: xy for i, xy in anchors.items()}
    out: dict[str, float] = {}
    t0 = time.perf_counter()
    p = locate(ds.samples, ds.calibration, options=LocateOptions(covariance=False))
    out["free:snapd"] = aligned_rmse(np.array([p.xy()[i] for i in ids]), T)
    p = locate(ds.samples, ds.calibration, anchors=anchors, options=LocateOptions(covariance=False))
    out["anch:snapd"] = _absolute(p.xy(), ds.truth, ds.corners)
    out["time:snapd"] = time.perf_counter() - t0
    out["free:smacof"] = aligned_rmse(smacof(D, mds), T)
    for huber in (False, True):
        key = "gtsam+huber" if huber else "gtsam"
        out[f"free:{key}"] = aligned_rmse(gtsam_lm(D, sigma, mds, huber=huber), T)
        g = gtsam_lm(D, sigma, mds, huber=huber, anchors=anchor_idx)
        out[f"anch:{key}"] = _absolute(
            {i: (float(g[k, 0]), float(g[k, 1])) for k, i in enumerate(ids)}, ds.truth, ds.corners
        )
    # The bound: one link per measured unordered pair, the handed calibration's n_p and sigma.
    pairs = {(min(s.tx, s.rx), max(s.tx, s.rx)) for s in ds.samples}
    ii = np.array([index[a] for a, _ in sorted(pairs)], dtype=np.intp)
    jj = np.array([index[b] for _, b in sorted(pairs)], dtype=np.intp)
    F = fisher_information(T, ii, jj, ds.calibration.a, ds.calibration.sigma_db)
    out["free:bound"] = math.sqrt(float(np.mean(relative_bound(F) ** 2)))
    fixed = [c for a in ds.corners for c in (2 * index[a], 2 * index[a] + 1)]
    C = node_covariances(F, fixed)
    others = [index[i] for i in ids if i not in ds.corners]
    out["anch:bound"] = math.sqrt(float(np.mean(C[others, 0, 0] + C[others, 1, 1])))
    return out


PEERS = ("gtsam", "gtsam+huber", "smacof")
KINDS = ("heavy-tails", "antenna", "correlated", "walls")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=3, help="draws per simulated channel (default 3)")
    parser.add_argument("--only", nargs="+", help="data sets whose name starts with one of these")
    args = parser.parse_args(argv)
    if args.seeds < 0:
        parser.error("--seeds must be >= 0")
    if bench_extra.missing("gtsam", "sklearn"):
        return 0
    makers: list[Callable[[], DataSet]] = [functools.partial(_same, ds) for ds in real_sets()]
    makers += [functools.partial(simulated, k, s) for k in KINDS for s in range(1, args.seeds + 1)]
    print(
        f"{'data set':22s} | {'anchor-free: snapd':>18s} {'GTSAM':>6s} {'+Huber':>6s} {'SMACOF':>6s} {'bound':>6s}"
        f" | {'anchored: snapd':>15s} {'GTSAM':>6s} {'+Huber':>6s} {'bound':>6s} | {'snapd s':>7s}"
    )
    wins = {"free": 0, "anch": 0}
    total = 0
    for make in makers:
        ds = make()
        if args.only and not any(ds.name.startswith(o) for o in args.only):
            continue
        r = evaluate(ds)
        total += 1
        for part in wins:
            best_peer = min(r[f"{part}:{k}"] for k in PEERS if f"{part}:{k}" in r)
            wins[part] += int(r[f"{part}:snapd"] <= best_peer)
        print(
            f"{ds.name:22s} | {r['free:snapd']:18.2f} {r['free:gtsam']:6.2f} {r['free:gtsam+huber']:6.2f}"
            f" {r['free:smacof']:6.2f} {r['free:bound']:6.2f} | {r['anch:snapd']:15.2f} {r['anch:gtsam']:6.2f}"
            f" {r['anch:gtsam+huber']:6.2f} {r['anch:bound']:6.2f} | {r['time:snapd']:7.1f}",
            flush=True,
        )
    print(f"snapd <= the best peer: anchor-free {wins['free']}/{total}, anchored {wins['anch']}/{total}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
