"""What a relinearization does to the streamed positions, against the batch solve and the bound.

    python -m benchmarks.recursive_relinearize start [SEED]        # the N = 160 test stream, warm start
    python -m benchmarks.recursive_relinearize daemon [SEED] [N]   # a daemon-like stream (no start)
    python -m benchmarks.recursive_relinearize sim MEASUREMENTS.csv TRUTH.csv CALIBRATION.toml

``start``: the stream of tests/estimator/recursive/test_update.py (``make_network(160, degree=10,
seed)``, 611 reports for seed 4), held by ``RecursiveEstimator.from_start`` at the truth plus 1 m of
noise with a 2 m prior. After 150, 400 and all reports it prints the aligned RMSE (best rigid fit to
the truth, reflection allowed) of the filter, of a relinearization from there (without and with the
restarts), of one that keeps the start prior at full strength, of the batch ``locate`` on exactly
the same samples, and the relative Cramer-Rao bound of the links seen so far (at the truth).

``daemon`` and ``sim``: a ``RecursiveEstimator(calibration)`` with the default options, as the
daemon's worker runs it (no start, sensors admitted as their links arrive), fed report by report
(three exchanges to a report, the order of the round). At every relinearization it prints the
served positions' aligned RMSE and 95 % ellipse coverage (truth in the stream's frame, the first
frame sensor left out, the second on its free coordinate) before and after; at the end, those of
the served stream and of the batch solve on the same samples.
"""

from __future__ import annotations

import copy
import sys
from collections.abc import Mapping, Sequence

import numpy as np

import snapd.estimator.recursive.relinearize as RL
from benchmarks.synthetic import make_network, reports
from snapd.domain import Sample
from snapd.estimator import Calibration, Positions, RecursiveEstimator, RecursiveOptions, locate
from snapd.estimator.coordinates import procrustes, relative_frame
from snapd.estimator.uncertainty import covers, fisher_information, relative_bound

Truth = Mapping[int, tuple[float, float]]


def aligned_rmse(xy: Mapping[int, Sequence[float]], truth: Truth) -> float:
    """RMSE after the best rigid fit (reflection allowed) of ``xy`` onto the truth."""
    ids = sorted(xy)
    a = np.array([xy[i] for i in ids], dtype=np.float64)
    b = np.array([truth[i] for i in ids], dtype=np.float64)
    fit = procrustes(a, b)
    return float(np.sqrt(np.mean(np.sum((fit.apply(a) - b) ** 2, axis=1))))


def served(p: Positions, truth: Truth) -> tuple[float, float, int]:
    """Aligned RMSE and 95 % coverage of the localizable nodes of ``p``, and how many there are."""
    loc = [n for n in p.nodes if n.localizable]
    if len(loc) < 3:
        return float("nan"), float("nan"), len(loc)
    rmse = aligned_rmse({n.id: (n.x, n.y) for n in loc}, truth)
    frame = p.info.get("frame_nodes", [])
    if p.frame != "relative" or len(frame) != 3:
        return rmse, float("nan"), len(loc)
    ids = sorted(truth)
    pts = np.array([truth[i] for i in ids])
    k = {i: m for m, i in enumerate(ids)}
    framed = relative_frame(pts, k[frame[0]], k[frame[1]], k[frame[2]]).apply(pts)
    hits = scored = 0
    for n in loc:
        if n.id == frame[0]:
            continue
        t = framed[k[n.id]]
        if n.id == frame[1]:
            hits += bool(abs(n.x - t[0]) <= 1.96 * np.sqrt(n.cov[0][0]))
        else:
            hits += covers(n, t)
        scored += 1
    return rmse, hits / max(scored, 1), len(loc)


def bound_rms(samples: Sequence[Sample], truth: Truth, calibration: Calibration) -> float:
    """RMS over the sensors seen of the relative Cramer-Rao bound of the links seen (at the truth)."""
    pairs = sorted({(min(s.tx, s.rx), max(s.tx, s.rx)) for s in samples})
    ids = sorted({i for p in pairs for i in p})
    k = {i: m for m, i in enumerate(ids)}
    pos = np.array([truth[i] for i in ids], dtype=np.float64)
    i = np.array([k[u] for u, _ in pairs], dtype=np.intp)
    j = np.array([k[v] for _, v in pairs], dtype=np.intp)
    b = relative_bound(fisher_information(pos, i, j, calibration.a, calibration.sigma_db), pos)
    return float(np.sqrt(np.mean(b**2)))


def _state_xy(est: RecursiveEstimator) -> dict[int, tuple[float, float]]:
    return {i: (float(est.x[2 * k]), float(est.x[2 * k + 1])) for i, k in est.index.items()}


def warm_start(seed: int) -> None:
    net = make_network(160, degree=10.0, seed=seed)
    rng = np.random.default_rng(seed)
    start = {i: (x + float(rng.normal()), y + float(rng.normal())) for i, (x, y) in net.positions.items()}
    stream = list(reports(net))
    print(
        f"seed {seed}: {len(stream)} reports, start aligned RMSE {aligned_rmse(start, net.positions):.2f} m"
    )
    opts = RecursiveOptions(relinearize_every=0, max_rank=12)
    est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, options=opts)
    for count, report in enumerate(stream, 1):
        est.update(report)
        if count not in (150, 400, len(stream)):
            continue
        samples = [s for r in stream[:count] for s in r]
        row = {"filter (streamed)": aligned_rmse(_state_xy(est), net.positions)}
        for name, restart, inflation in (
            ("relinearized", False, RL.START_PRIOR_INFLATION),
            ("relinearized with restarts", True, RL.START_PRIOR_INFLATION),
            ("relinearized, start prior at full strength", False, 1.0),
        ):
            other = copy.deepcopy(est)
            kept = RL.START_PRIOR_INFLATION
            RL.START_PRIOR_INFLATION = inflation
            try:
                other.relinearize(restart=restart, covariance=True)
            finally:
                RL.START_PRIOR_INFLATION = kept
            row[name] = aligned_rmse(_state_xy(other), net.positions)
        batch = locate(samples, net.calibration)
        loc = {n.id: (n.x, n.y) for n in batch.nodes if n.localizable}
        row[f"batch locate ({len(loc)} localizable)"] = aligned_rmse(loc, net.positions)
        row["relative CRB, RMS over the sensors seen"] = bound_rms(samples, net.positions, net.calibration)
        print(f"after {count} reports ({len(est.book.nodes)} sensors seen, {est.book.size} link means):")
        for name, value in row.items():
            print(f"    {name:44s} {value:6.2f} m")


def stream(calibration: Calibration, batches: Sequence[list[Sample]], truth: Truth) -> None:
    est = RecursiveEstimator(calibration)
    original = est.relinearize

    def traced(*, restart: bool = True, covariance: bool | None = None) -> None:
        before = served(est.positions(), truth)
        original(restart=restart, covariance=covariance)
        after = served(est.positions(), truth)
        print(
            f"report {est.reports:6d} relinearize(restart={restart}): {before[2]:4d} localizable, "
            f"RMSE {before[0]:6.2f} -> {after[0]:6.2f} m, 95 % coverage {before[1]:.0%} -> {after[1]:.0%}"
        )

    est.relinearize = traced  # type: ignore[method-assign]
    for batch in batches:
        est.update(batch, t=batch[-1].t)
    rmse, cov, n = served(est.positions(), truth)
    samples = [s for b in batches for s in b]
    batch_p = locate(samples, calibration)
    b_rmse, b_cov, b_n = served(batch_p, truth)
    print(f"end of round: streamed {n} localizable, RMSE {rmse:.2f} m, 95 % coverage {cov:.0%}")
    print(f"              batch    {b_n} localizable, RMSE {b_rmse:.2f} m, 95 % coverage {b_cov:.0%}")
    print(
        f"              relative CRB RMS over the sensors seen {bound_rms(samples, truth, calibration):.2f} m"
    )


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in ("start", "daemon", "sim"):
        sys.stderr.write(__doc__ or "")
        return 2
    if argv[0] == "start":
        warm_start(int(argv[1]) if len(argv) > 1 else 4)
    elif argv[0] == "daemon":
        seed = int(argv[1]) if len(argv) > 1 else 4
        n = int(argv[2]) if len(argv) > 2 else 160
        net = make_network(n, degree=10.0, seed=seed)
        stream(net.calibration, list(reports(net)), net.positions)
    else:
        from snapd.formats import read_calibration_toml, read_measurements_csv, read_positions_csv

        samples = read_measurements_csv(argv[1])
        truth = read_positions_csv(argv[2])
        # Every third exchange completes an RSSI_REPORT (snapd.sim.sweep): six samples, in round order.
        batches = [samples[k : k + 6] for k in range(0, len(samples), 6)]
        stream(read_calibration_toml(argv[3]), batches, truth)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
