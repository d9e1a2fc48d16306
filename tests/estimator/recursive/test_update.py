"""Eq. 11-14 as pure functions: sequential == batch, the column form and the low-rank covariance
equal the dense equations."""

from __future__ import annotations

import numpy as np
import pytest

import snapd.estimator.recursive.update as U
from snapd.estimator.recursive.update import (
    SMALL_FOLD,
    LowRankCovariance,
    iterated_update,
    predict,
    update,
    update_columns,
)


def _spd(n: int, rng: np.random.Generator) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T / n + np.eye(n)


def test_sequential_linear_updates_equal_the_batch_solve() -> None:
    rng = np.random.default_rng(1)
    n, m = 8, 30
    x0 = rng.normal(size=n)
    P0 = _spd(n, rng)
    H = rng.normal(size=(m, n))
    r = rng.uniform(0.5, 2.0, size=m)
    z = H @ rng.normal(size=n) + rng.normal(size=m) * np.sqrt(r)
    x, P = x0, P0
    for k in range(0, m, 3):  # three measurements per update, like one RSSI_REPORT
        sl = slice(k, k + 3)
        x, P = update(x, P, z[sl], np.diag(r[sl]), H[sl])
    info = np.linalg.inv(P0) + H.T @ np.diag(1 / r) @ H
    P_batch = np.linalg.inv(info)
    x_batch = P_batch @ (np.linalg.inv(P0) @ x0 + H.T @ (z / r))
    np.testing.assert_allclose(x, x_batch, atol=1e-9)
    np.testing.assert_allclose(P, P_batch, atol=1e-9)


def test_iterated_update_with_one_iteration_is_update_and_converges_on_a_nonlinear_model() -> None:
    rng = np.random.default_rng(2)
    P = _spd(4, rng)
    x = rng.normal(size=4)
    H = rng.normal(size=(2, 4))
    z = rng.normal(size=2)
    R = np.eye(2) * 0.3
    a = update(x, P, z, R, H)
    b = iterated_update(x, P, z, R, lambda s: (H @ s, H), iterations=1)
    np.testing.assert_allclose(a[0], b[0], atol=1e-12)
    np.testing.assert_allclose(a[1], b[1], atol=1e-12)

    # A range to a known point: the iterated form reaches the maximum a posteriori point.
    target = np.array([3.0, 4.0])

    def rng_model(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = float(np.hypot(*(s - target)))
        return np.array([d]), ((s - target) / d).reshape(1, 2)

    s0, P0, zr, Rr = np.array([0.5, 0.0]), np.diag([4.0, 0.5]), np.array([2.0]), np.eye(1) * 0.01
    s_it, _ = iterated_update(s0, P0, zr, Rr, rng_model, iterations=200)

    def gradient(s: np.ndarray) -> np.ndarray:
        h, J = rng_model(s)
        return np.asarray(np.linalg.inv(P0) @ (s - s0) - J.T @ np.linalg.inv(Rr) @ (zr - h))

    s_one, _ = iterated_update(s0, P0, zr, Rr, rng_model, iterations=1)
    # Far from the prior, one EKF step overshoots (gradient ~150); the damped iteration gets there.
    assert np.linalg.norm(gradient(s_one)) > 100.0
    assert np.linalg.norm(gradient(s_it)) < 0.05


@pytest.mark.parametrize("n", [40, SMALL_FOLD + 40])  # folded by numpy's loops, and by BLAS dsyrk
def test_column_form_and_low_rank_covariance_equal_the_dense_update(n: int) -> None:
    rng = np.random.default_rng(3)
    P_dense = _spd(n, rng)
    x_dense = rng.normal(size=n)
    lazy = LowRankCovariance(P_dense, max_rank=7)  # small: forces several folds
    x_cols = x_dense.copy()
    for _ in range(25):
        cols = np.sort(rng.choice(n, size=6, replace=False)).astype(np.intp)
        Hc = rng.normal(size=(3, 6))
        H = np.zeros((3, n))
        H[:, cols] = Hc
        z = rng.normal(size=3)
        R = np.diag(rng.uniform(0.5, 2.0, size=3))
        x_dense, P_dense = update(x_dense, P_dense, z, R, H)

        def model(xc: np.ndarray, Hc: np.ndarray = Hc) -> tuple[np.ndarray, np.ndarray]:
            return Hc @ xc, Hc

        x_cols = update_columns(x_cols, lazy, cols, model, z, R)
        np.testing.assert_allclose(lazy.columns(cols), P_dense[:, cols], atol=1e-10)
    np.testing.assert_allclose(x_cols, x_dense, atol=1e-10)
    blocks = lazy.node_blocks()  # read with down-dates still pending
    for k in range(n // 2):
        np.testing.assert_allclose(blocks[k], P_dense[2 * k : 2 * k + 2, 2 * k : 2 * k + 2], atol=1e-10)
    np.testing.assert_allclose(lazy.dense(), P_dense, atol=1e-10)


def test_predict_adds_process_noise_only() -> None:
    x, P = np.ones(2), np.eye(2)
    x2, P2 = predict(x, P, np.eye(2) * 0.5)
    np.testing.assert_array_equal(x2, x)
    np.testing.assert_array_equal(P2, np.eye(2) * 1.5)
    lazy = LowRankCovariance(np.eye(4))
    lazy.add_diagonal(np.array([1, 2], dtype=np.intp), np.array([0.5, 0.25]))
    np.testing.assert_array_equal(np.diag(lazy.dense()), [1.0, 1.5, 1.25, 1.0])


def test_update_keeps_the_covariance_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(4)
    x, P = np.zeros(6), np.eye(6) * 100.0
    for _ in range(200):
        H = rng.normal(size=(3, 6))
        x, P = update(x, P, rng.normal(size=3), np.eye(3) * 1e-3, H)
    assert np.allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0


def test_growing_the_low_rank_covariance_keeps_pending_downdates() -> None:
    rng = np.random.default_rng(5)
    n = 10
    P_dense = _spd(n, rng)
    lazy = LowRankCovariance(P_dense, max_rank=12)
    x = np.zeros(n)
    cols = np.array([1, 4, 7], dtype=np.intp)
    Hc = rng.normal(size=(2, 3))
    H = np.zeros((2, n))
    H[:, cols] = Hc
    R = np.eye(2) * 0.5
    _, P_dense = update(x, P_dense, np.ones(2), R, H)
    update_columns(x, lazy, cols, lambda xc: (Hc @ xc, Hc), np.ones(2), R)  # pending in the factor
    lazy.grow(np.array([9.0, 4.0]))
    grown = np.zeros((n + 2, n + 2))
    grown[:n, :n] = P_dense
    grown[n, n], grown[n + 1, n + 1] = 9.0, 4.0
    np.testing.assert_allclose(lazy.dense(), grown, atol=1e-12)
    np.testing.assert_allclose(lazy.columns(np.array([n, 2], dtype=np.intp)), grown[:, [n, 2]], atol=1e-12)


def test_the_small_lapack_helpers_equal_numpy_linalg_and_refuse_bad_matrices() -> None:
    rng = np.random.default_rng(21)
    for m in range(1, 7):  # one report: up to six link measurements
        S = _spd(m, rng)
        b = rng.normal(size=m)
        np.testing.assert_allclose(U._solve_small(S, b), np.linalg.solve(S, b), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(U._inv_small(S), np.linalg.inv(S), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(
            U._inv_cholesky(S), np.linalg.inv(np.linalg.cholesky(S)), rtol=1e-12, atol=1e-14
        )
        assert np.array_equal(np.triu(U._inv_cholesky(S), 1), np.zeros((m, m)))
    with pytest.raises(np.linalg.LinAlgError):
        U._solve_small(np.ones((3, 3)), np.ones(3))
    with pytest.raises(np.linalg.LinAlgError):
        U._inv_cholesky(np.diag([1.0, -1.0, 2.0]))


def test_a_streamed_network_is_unchanged_by_the_direct_lapack_calls(monkeypatch: pytest.MonkeyPatch) -> None:
    """The whole recursive stream (iterated updates, folds by BLAS) against the numpy.linalg path."""
    from benchmarks.synthetic import make_network, reports
    from snapd.estimator import RecursiveEstimator, RecursiveOptions

    net = make_network(160, degree=10.0, seed=4)  # state 320 > SMALL_FOLD: folded by dsyrk
    rng = np.random.default_rng(4)
    start = {i: (x + float(rng.normal()), y + float(rng.normal())) for i, (x, y) in net.positions.items()}
    stream = list(reports(net))[:150]

    def run() -> tuple[np.ndarray, np.ndarray]:
        opts = RecursiveOptions(relinearize_every=0, max_rank=12)
        est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, options=opts)
        for report in stream:
            est.update(report)
        assert est.P is not None
        return est.x.copy(), est.P.dense()

    x_new, P_new = run()
    calls = {"solve": 0, "cholesky": 0}

    def solve(S: np.ndarray, b: np.ndarray) -> np.ndarray:
        calls["solve"] += 1
        return np.asarray(np.linalg.solve(S, b))

    def inv_cholesky(S: np.ndarray) -> np.ndarray:
        calls["cholesky"] += 1
        return np.asarray(np.linalg.inv(np.linalg.cholesky(S)))

    monkeypatch.setattr(U, "_solve_small", solve)
    monkeypatch.setattr(U, "_inv_small", np.linalg.inv)
    monkeypatch.setattr(U, "_inv_cholesky", inv_cholesky)
    x_old, P_old = run()
    assert calls["cholesky"] >= len(stream) - 10  # the old path ran once per applied report
    assert calls["solve"] >= calls["cholesky"]
    np.testing.assert_allclose(x_new, x_old, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(P_new, P_old, rtol=0.0, atol=1e-9)


def test_a_streamed_network_equals_the_path_before_the_speed_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """The faster per-report path (pairs of columns read together, one product for the down-date
    and the step, ``dot`` on the small systems, a diagonal ``R``, the link model's Jacobian in one
    scatter) against the code before it (``reference``) on one stream, within 1e-9; then the
    covariance rebuilt by Cholesky against the LU inverse from the same state.

    (A relinearization's mean is not compared across the two paths: its Gauss-Newton stopping rule
    turns differences of 1e-14 in its input into about 1e-7 m.)"""
    import copy

    import snapd.estimator.recursive.estimator as E
    import snapd.estimator.recursive.relinearize as RL
    from benchmarks.synthetic import make_network, reports
    from snapd.estimator import RecursiveEstimator, RecursiveOptions
    from tests.estimator.recursive import reference

    net = make_network(160, degree=10.0, seed=5)  # state 320 > SMALL_FOLD: folded by dsyrk
    rng = np.random.default_rng(5)
    start = {i: (x + float(rng.normal()), y + float(rng.normal())) for i, (x, y) in net.positions.items()}
    stream = list(reports(net))[:300]

    def run() -> RecursiveEstimator:
        opts = RecursiveOptions(relinearize_every=0, max_rank=12)
        est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, options=opts)
        for report in stream:
            est.update(report)
        return est

    new = run()
    with monkeypatch.context() as patch:
        patch.setattr(E, "LowRankCovariance", reference.LowRankCovariance)
        patch.setattr(E, "update_columns", reference.update_columns)
        patch.setattr(E.RecursiveEstimator, "_link_model", reference.link_model)
        old = run()
    assert new.P is not None
    assert old.P is not None
    assert type(old.P).__module__ == reference.__name__  # the old class ran
    np.testing.assert_allclose(new.x, old.x, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(new.P.dense(), old.P.dense(), rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(new.P.node_blocks(), old.P.node_blocks(), rtol=0.0, atol=1e-9)

    lu = copy.deepcopy(new)
    new.relinearize(restart=False, covariance=True)
    monkeypatch.setattr(RL, "_spd_inverse", reference._spd_inverse)
    lu.relinearize(restart=False, covariance=True)
    assert new.P is not None
    assert lu.P is not None
    assert np.array_equal(new.x, lu.x)
    # Two inverses of an ill-conditioned information (the start priors weakened 10^4 times: entries
    # up to about 530 m^2) agree to the rounding of either: about 4e-12 of the largest entry.
    scale = float(np.abs(lu.P.dense()).max())
    np.testing.assert_allclose(new.P.dense(), lu.P.dense(), rtol=0.0, atol=1e-10 * scale)
    np.testing.assert_allclose(new.P.node_blocks(), lu.P.node_blocks(), rtol=0.0, atol=1e-10 * scale)


def test_the_paired_column_read_equals_the_lower_triangle() -> None:
    """``_base_columns`` reads a sensor's two columns together: the same numbers as one at a time,
    for pairs, lone columns and odd starts, from a base whose upper triangle is garbage."""
    rng = np.random.default_rng(8)
    n = 40
    S = _spd(n, rng)
    base = np.tril(S) + np.triu(rng.normal(size=(n, n)), 1)  # the upper triangle stale
    lazy = LowRankCovariance(S)
    lazy.base = np.asfortranarray(base)
    for idx in ([0, 1, 6, 7, 38, 39], [3, 4], [5, 12, 13, 20], [39], [0, 2, 3, 30, 31]):
        cols = np.array(idx, dtype=np.intp)
        np.testing.assert_array_equal(lazy._base_columns(cols), S[:, cols])
