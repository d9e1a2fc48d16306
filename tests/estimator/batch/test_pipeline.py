"""The batch pipeline's search: the large-network start (landmark MDS-MAP alone folds sparse
networks; SMACOF unfolds them) and the model without offsets solved from every start.

Exercised on an 800-node network by lowering the two thresholds (landmark MDS-MAP and the single
start of large networks) so the test stays fast: the same code path as N = 2000 and beyond.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from benchmarks.synthetic import make_network
from snapd.estimator import LocateOptions, Measurements, fit_calibration, locate, starts
from snapd.estimator.batch import pipeline, solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.model import link_channel
from snapd.formats import read_measurements_csv, read_positions_csv


def test_large_sparse_network_is_not_left_folded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pipeline, "MULTI_START_LIMIT", 100)
    monkeypatch.setattr(starts, "LANDMARK_THRESHOLD", 100)
    # Seed 0 at degree ~13: landmark MDS-MAP then the solve ends at 63 m aligned RMSE (measured).
    net = make_network(800, degree=12.0, seed=0)
    meas = Measurements.from_samples(net.samples, net.calibration)
    truth = np.array([net.positions[int(i)] for i in meas.node_ids])
    opts = LocateOptions(covariance=False, offsets="off")
    assert pipeline.start_names("auto", 800) == ("smacof",)
    got = locate(meas, net.calibration, options=opts).by_id()
    est = np.array([(got[int(i)].x, got[int(i)].y) for i in meas.node_ids])
    # The oracle: the same likelihood solved from the true layout.
    links = links_for(meas, "average")
    channel = link_channel(links, net.calibration, meas.node_ids)
    none = np.zeros(0, dtype=np.intp)
    problem = pipeline.make_problem(links, channel, net.calibration, opts, none, np.zeros((0, 2)), False)
    oracle = solver.levenberg_marquardt(problem, truth.copy(), max_iterations=opts.max_iterations)
    oracle_rmse = aligned_rmse(oracle.positions, truth)
    assert aligned_rmse(est, truth) < 2.0 * oracle_rmse


def test_smacof_refines_each_connected_part() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(0.0, 10.0, size=(6, 2))
    b = rng.uniform(0.0, 10.0, size=(5, 2)) + 100.0
    points = np.vstack([a, b])
    pairs = [(i, j) for i in range(6) for j in range(i + 1, 6)]
    pairs += [(i, j) for i in range(6, 11) for j in range(i + 1, 11)]
    i = np.array([p[0] for p in pairs], dtype=np.intp)
    j = np.array([p[1] for p in pairs], dtype=np.intp)
    ranges = starts.PairRanges(11, i, j, np.hypot(*(points[i] - points[j]).T))
    start = points + rng.normal(0.0, 2.0, size=points.shape)
    refined = starts.smacof(ranges, start, iterations=2000, tol=1e-12)
    for part in (slice(0, 6), slice(6, 11)):
        assert aligned_rmse(refined[part], points[part]) < 1e-3 < aligned_rmse(start[part], points[part])
        assert np.allclose(refined[part].mean(axis=0), start[part].mean(axis=0))


def test_dropping_offsets_keeps_the_lowest_plain_cost_over_every_start() -> None:
    # The model without offsets is solved from the offsets' solution and from the starts: its
    # result is never worse (in its own cost) than a solve from any of the starts.
    net = make_network(12, sigma_over_np=1.7, seed=4)
    meas = Measurements.from_samples(net.samples, net.calibration)
    truth = np.array([net.positions[int(i)] for i in meas.node_ids])
    opts = LocateOptions(covariance=False)
    links = links_for(meas, "average")
    channel = link_channel(links, net.calibration, meas.node_ids)
    none = np.zeros(0, dtype=np.intp)
    with_offsets = pipeline.make_problem(links, channel, net.calibration, opts, none, np.zeros((0, 2)), True)
    # The offsets' solution started from a folded layout (three sensors mirrored across x = mean).
    folded = truth.copy()
    folded[:3, 0] = 2.0 * truth[:, 0].mean() - folded[:3, 0]
    result = solver.levenberg_marquardt(with_offsets, folded, max_iterations=opts.max_iterations)
    problem, kept = pipeline._keep_significant_offsets(with_offsets, result, opts, [truth])
    plain = pipeline.make_problem(links, channel, net.calibration, opts, none, np.zeros((0, 2)), False)
    from_truth = solver.levenberg_marquardt(plain, truth.copy(), max_iterations=opts.max_iterations)
    from_fold = solver.levenberg_marquardt(plain, result.positions, max_iterations=opts.max_iterations)
    assert not problem.offsets  # unbiased sensors: the offsets are not significant
    assert kept.cost <= min(from_truth.cost, from_fold.cost) + 1e-9


UTAH = (
    Path(os.environ.get("SNAPD_SHARED_DATA") or Path(__file__).resolve().parents[4] / "shared" / "data")
    / "utah-rti28"
)


@pytest.mark.slow
@pytest.mark.timeout(900)  # about 30 s on a quiet machine (102,195 samples), minutes under load
@pytest.mark.skipif(not (UTAH / "measurements.csv").is_file(), reason="shared data utah-rti28 absent")
def test_the_ring_is_not_left_in_the_offsets_solutions_basin() -> None:
    # utah-rti28 (28 nodes on a ring, calibration fitted on the truth): the offsets are dropped,
    # and the model without them, solved only from the offsets' solution, stayed at 3.53 m
    # aligned RMSE; from the multi-start's own starts it reaches 1.48 m at a lower cost.
    samples = read_measurements_csv(UTAH / "measurements.csv")
    truth = read_positions_csv(UTAH / "positions.csv")
    cal = fit_calibration(samples, truth, robust=False).calibration
    got = locate(samples, cal, options=LocateOptions(covariance=False))
    ids = sorted(truth)
    est = np.array([got.xy()[i] for i in ids])
    assert aligned_rmse(est, np.array([truth[i] for i in ids])) < 2.0
