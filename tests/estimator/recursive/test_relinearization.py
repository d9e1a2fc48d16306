"""What a relinearization does to the streamed positions on partial data (docs/benchmarks.md,
"Relinearizing a partial stream"): it solves the link means alone, like the batch solve, and a
sensor the links do not fix is served as such."""

from __future__ import annotations

import copy

import numpy as np
import pytest

import snapd.estimator.recursive.relinearize as RL
from benchmarks.recursive_relinearize import aligned_rmse
from benchmarks.synthetic import make_network, reports
from snapd.estimator import RecursiveEstimator, RecursiveOptions, locate
from snapd.estimator.recursive.report import streaming_positions


def _xy(est: RecursiveEstimator) -> dict[int, tuple[float, float]]:
    return {i: (float(est.x[2 * k]), float(est.x[2 * k + 1])) for i, k in est.index.items()}


def test_relinearizing_a_partial_stream_solves_its_links_like_the_batch(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The N = 160 stream of test_update.py after 400 of its 605 reports: the filter's 1.2 m is its
    start (the truth plus 1 m, held by a 2 m prior); the links alone place the sensors no better
    than the batch solve does on the same samples (5-6 m; relative bound 6.3 m RMS). With the start
    prior at full strength the relinearization keeps the filter's layout: no start, estimate, gauge
    or prior is lost on the way."""
    net = make_network(160, degree=10.0, seed=5)
    rng = np.random.default_rng(5)
    start = {i: (x + float(rng.normal()), y + float(rng.normal())) for i, (x, y) in net.positions.items()}
    stream = list(reports(net))[:400]
    opts = RecursiveOptions(relinearize_every=0, max_rank=12)
    est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, options=opts)
    for report in stream:
        est.update(report)
    filtered = aligned_rmse(_xy(est), net.positions)
    assert filtered < 1.5

    links_only = copy.deepcopy(est)
    links_only.relinearize(restart=False, covariance=True)
    batch = locate([s for r in stream for s in r], net.calibration)
    placed = {n.id: (n.x, n.y) for n in batch.nodes if n.localizable}
    assert len(placed) > 120
    relinearized = aligned_rmse(_xy(links_only), net.positions)
    assert 4.0 < relinearized < 1.2 * aligned_rmse(placed, net.positions)

    monkeypatch.setattr(RL, "START_PRIOR_INFLATION", 1.0)
    with_prior = copy.deepcopy(est)
    with_prior.relinearize(restart=False, covariance=True)
    assert aligned_rmse(_xy(with_prior), net.positions) < filtered + 0.1


def test_a_streamed_sensor_the_links_do_not_fix_is_not_rigid() -> None:
    """A sensor whose variance is beyond (100 x the network's extent)² (one the relinearization let
    run off, ``snapd sim hall``) is served ``not_rigid``, not localizable; the others are not."""
    net = make_network(12, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=31)
    est = RecursiveEstimator(net.calibration, options=RecursiveOptions(sigma_fast_db=0.5))
    for report in reports(net):
        est.update(report)
    assert est.P is not None
    blocks = est.P.node_blocks() * est.covariance_scale
    assert all(n.localizable for n in est.positions().nodes)
    k = est.index[7]
    x = est.x.copy()
    x[2 * k : 2 * k + 2] = (-700.0, -600.0)  # far outside the 17 m network, as in the hall
    blocks[k] = np.diag([3e4, 3.5e4]) ** 2
    served = streaming_positions(
        est.book, est.index, x, blocks, frame_ids=est.frame_ids, absolute=False, moving=(), info={}
    ).by_id()
    assert not served[7].localizable
    assert "not_rigid" in served[7].flags
    assert served[7].mirror is None
    assert all(n.localizable and not n.flags for i, n in served.items() if i != 7)
