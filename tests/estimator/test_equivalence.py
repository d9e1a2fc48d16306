"""The batch solve and the recursive estimator share one RSS model and one offsets policy: on the
same state and samples they give the same residuals, Jacobian, cost and offset decision."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.estimator import HUBER_K, Calibration, RecursiveEstimator, RecursiveOptions, offsets
from snapd.estimator.batch import pipeline, solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.model import Measurements, link_channel, predict_rssi
from snapd.estimator.options import LocateOptions
from snapd.estimator.recursive import relinearize
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-23.0, c=-37.69, sigma_db=3.9)
N = 12


def _case(
    mode: str, seed: int, max_range_m: float | None = None
) -> tuple[Measurements, RecursiveEstimator, np.ndarray, np.ndarray, np.ndarray]:
    """Samples of a 12-sensor network, a recursive estimator holding them at a perturbed state, and
    that state's positions and offsets in id order (the batch's node order)."""
    rng = np.random.default_rng(seed)
    truth = random_layout(N, 12.0, rng)
    offs = rng.normal(0.0, 3.0, N)
    meas = simulate(
        truth,
        a=CAL.a,
        c=CAL.c,
        sigma_db=CAL.sigma_db,
        rng=rng,
        samples=3,
        sigma_fast_db=1.5,
        tx_offset_db=offs,
        max_range_m=max_range_m,
    )
    pos = truth + rng.normal(0.0, 0.7, truth.shape)
    t = rng.normal(0.0, 2.0, N)
    r = t.copy() if mode == "merge" else rng.normal(0.0, 2.0, N)
    ids = [int(i) for i in meas.node_ids]
    options = RecursiveOptions(link_mode=mode, offsets="on", huber_k=HUBER_K)  # type: ignore[arg-type]
    est = RecursiveEstimator.from_start(
        CAL, {i: tuple(pos[k]) for k, i in enumerate(ids)}, sigma_m=5.0, options=options
    )
    for tx, rx, value in zip(meas.tx, meas.rx, meas.rssi, strict=True):
        a, b = ids[tx], ids[rx]
        est.book.add(est.book.key(a, b), float(value), a, b)
    est.use_offsets = True
    est.tx_offset, est.rx_offset = t.copy(), r.copy()
    return meas, est, pos, t, r


def _batch(
    meas: Measurements, est: RecursiveEstimator, mode: str, with_offsets: bool
) -> tuple[solver.Problem, list[tuple[int, int]]]:
    """The batch problem of the same links, each whitened by the recursive estimator's variance."""
    links = links_for(meas, mode)
    ids = [int(i) for i in meas.node_ids]
    keys = [est.book.key(ids[i], ids[j]) for i, j in zip(links.tx, links.rx, strict=True)]
    sigma = np.sqrt(np.array([est.book.variance(int(k)) for k in links.count]))
    problem = solver.Problem(
        links, link_channel(links, CAL, meas.node_ids), sigma, huber_k=HUBER_K, offsets=with_offsets
    )
    return problem, keys


@pytest.mark.parametrize("mode", ["separate", "merge"])
def test_residuals_and_jacobian_are_the_same(mode: str) -> None:
    meas, est, pos, t, r = _case(mode, seed=3)
    problem, keys = _batch(meas, est, mode, with_offsets=True)
    v = np.concatenate([pos.reshape(-1), t, r])
    e_batch, J = solver.link_residuals(problem, v)
    rel = relinearize.solve(
        est.book, est._filter_state(), None, [], offsets=True, huber_k=HUBER_K, covariance=False, iterations=0
    )
    order = [rel.keys.index(k) for k in keys]
    assert len(rel.keys) == len(keys)
    np.testing.assert_allclose(rel.residuals[order], e_batch, rtol=0, atol=1e-12)
    # The filter's update linearizes the same model (offsets held in the channel).
    h, H = est._link_model(keys, list(range(N)))(pos.reshape(-1))
    np.testing.assert_allclose(h, predict_rssi(pos, problem.links, problem.channel, t, r), rtol=0, atol=1e-12)
    positions_part = J.toarray()[:, : 2 * N] * problem.sigma[:, None]
    np.testing.assert_allclose(H, positions_part, rtol=0, atol=1e-12)


@pytest.mark.parametrize("with_offsets", [True, False])
@pytest.mark.parametrize("mode", ["separate", "merge"])
def test_cost_is_the_same_in_one_convention(mode: str, with_offsets: bool) -> None:
    meas, est, pos, t, r = _case(mode, seed=5)
    problem, _ = _batch(meas, est, mode, with_offsets)
    v = np.concatenate([pos.reshape(-1), t, r] if with_offsets else [pos.reshape(-1)])
    if not with_offsets:
        est.use_offsets = False
        est.tx_offset, est.rx_offset = np.zeros(N), np.zeros(N)
    rel = relinearize.solve(
        est.book,
        est._filter_state(),
        None,
        [],
        offsets=with_offsets,
        huber_k=HUBER_K,
        covariance=False,
        iterations=0,
    )
    # At the start the state sits on its priors' means: only the links and the offsets' prior cost.
    assert rel.cost == pytest.approx(solver.total_cost(problem, v), rel=1e-12)


@pytest.mark.parametrize("mode", ["separate", "merge"])
@pytest.mark.parametrize("max_range_m", [None, 4.0])
def test_the_offset_decision_is_the_same(mode: str, max_range_m: float | None) -> None:
    """Whether offsets are tried (dense: yes; sparse: not every sensor has three neighbours), over
    how many unknowns the test runs, and the test itself on the costs above."""
    meas, est, _pos, _t, _r = _case(mode, seed=7, max_range_m=max_range_m)
    links = links_for(meas, mode)
    active = np.flatnonzero(links.degree() > 0).astype(np.intp)
    opts = LocateOptions(offsets="auto", bidirectional=mode)  # type: ignore[arg-type]
    tried = pipeline.use_offsets(opts, links, active)
    assert tried == est._offsets_testable()
    assert tried == (max_range_m is None)
    k = offsets.identifiable(N, bool(links.symmetric.all()))
    assert k == offsets.identifiable(N, est.book.symmetric)
    problem, _ = _batch(meas, est, mode, with_offsets=True)
    rel = relinearize.solve(
        est.book, est._filter_state(), None, [], offsets=True, huber_k=HUBER_K, covariance=False, iterations=0
    )
    plain = relinearize.solve(
        est.book,
        est._filter_state(),
        None,
        [],
        offsets=False,
        huber_k=HUBER_K,
        covariance=False,
        iterations=0,
    )
    batch_plain, _ = _batch(meas, est, mode, with_offsets=False)
    pos = est.x
    batch_costs = (
        solver.total_cost(problem, np.concatenate([pos, est.tx_offset, est.rx_offset])),
        solver.total_cost(batch_plain, pos),
    )
    assert (rel.cost, plain.cost) == pytest.approx(batch_costs, rel=1e-12)
    assert offsets.significant(rel.cost, plain.cost, k) == offsets.significant(*batch_costs, k)
