"""The batch solve's linear algebra: assembled normal equations equal scipy's products, L D L'
solves equal dense ones, and the sparse and dense paths reach the same optimum."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import scipy.sparse as sp

from snapd.estimator import Calibration
from snapd.estimator.batch import solver
from snapd.estimator.batch.normal_equations import LinearSolver, NormalAssembler, upper_of
from snapd.estimator.batch.solver import Problem, levenberg_marquardt
from snapd.estimator.bidirectional import links_for
from snapd.estimator.limits import DENSE_LIMIT
from snapd.estimator.model import link_channel, state_jacobian
from snapd.estimator.robust import huber_weights
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)


def _problem(
    n: int, seed: int, *, offsets: bool = False, mode: str = "average"
) -> tuple[Problem, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 5.0 * np.sqrt(n), rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng, max_range_m=14.0)
    links = links_for(meas, mode)
    channel = link_channel(links, CAL, meas.node_ids)
    sigma = solver.rss_sigma(links, CAL.sigma_db)
    return Problem(links, channel, sigma, offsets=offsets), truth


def _full(upper: sp.spmatrix) -> np.ndarray:
    U = upper.toarray()
    return np.asarray(U + U.T - np.diag(np.diag(U)))


@pytest.mark.parametrize(("offsets", "mode"), [(False, "average"), (True, "separate"), (True, "average")])
def test_assembled_normal_equations_equal_scipy_products(offsets: bool, mode: str) -> None:
    p, truth = _problem(120, seed=2, offsets=offsets, mode=mode)
    v = solver.initial_state(p, truth + np.random.default_rng(0).normal(0.0, 1.0, truth.shape))
    A, _, e, _ = solver._normal(p, v)
    e, J = solver.link_residuals(p, v)
    pe, PJ, _ = solver.prior_rows(p, v)
    asm = NormalAssembler(p.n_state, J, PJ, p.links.tx, p.links.rx)
    w = huber_weights(e, p.huber_k)
    pw = np.where(solver.prior_rows(p, v)[2] > 0, huber_weights(pe, p.offset_huber_k), 1.0)
    got = _full(asm.pattern.csc(asm.gauss_newton(J, w, PJ, pw)))
    want = A.toarray()
    assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
    curv = _full(asm.pattern.csc(asm.curvature(*solver._curvature_blocks(p, v, w * e))))
    want_c = solver._curvature(p, v, w * e).toarray()
    assert np.abs(curv - want_c).max() <= 1e-12 * np.abs(want_c).max()
    x = np.random.default_rng(1).normal(size=p.n_state)
    data = asm.gauss_newton(J, w, PJ, pw)
    np.testing.assert_allclose(asm.pattern.matvec(data, x), want @ x, rtol=1e-10, atol=1e-12)


def _damped(p: Problem, v: np.ndarray) -> tuple[sp.csr_matrix, np.ndarray]:
    A, g, _, _ = solver._normal(p, v)
    d = A.diagonal()
    return sp.csr_matrix(A + sp.diags(1e-3 * (d + 1e-9 * d.mean()))), g


def test_ldl_solves_equal_dense_solves_across_refactorizations() -> None:
    p, truth = _problem(400, seed=3)
    ldl = LinearSolver()
    rng = np.random.default_rng(0)
    pattern = None
    for _ in range(3):  # the first analyses the pattern, the later ones only refactorize
        M, g = _damped(p, solver.initial_state(p, truth + rng.normal(0.0, 1.0, truth.shape)))
        upper, data = upper_of(M)
        if pattern is not None and np.array_equal(upper.keys, pattern.keys):
            upper = pattern  # the same pattern object: numeric refactorization only
        pattern = upper
        got = ldl.solve(upper, data, g)
        dense = np.linalg.solve(M.toarray(), g)
        assert np.abs(got - dense).max() <= 1e-9 * np.abs(dense).max()


def test_a_zero_pivot_is_a_linalg_error() -> None:
    n = 700
    M = sp.csr_matrix(sp.block_diag([sp.csr_matrix(np.ones((2, 2))), sp.identity(n - 2)]))
    upper, data = upper_of(M)
    with pytest.raises(np.linalg.LinAlgError):
        LinearSolver().solve(upper, data, np.ones(n))


def test_sparse_and_dense_solves_reach_the_same_optimum(monkeypatch: pytest.MonkeyPatch) -> None:
    p, truth = _problem(350, seed=5)
    assert p.n_state > DENSE_LIMIT
    start = truth + np.random.default_rng(1).normal(0.0, 0.5, truth.shape)
    sparse = levenberg_marquardt(p, start, max_iterations=200)
    monkeypatch.setattr(solver, "DENSE_LIMIT", 10**6)
    dense = levenberg_marquardt(p, start, max_iterations=200)
    assert sparse.iterations == dense.iterations
    assert abs(sparse.cost - dense.cost) <= 1e-9 * dense.cost
    # The two solves' rounding differs at 1e-12 and grows along the iterations: 5e-6 m at the end
    # here since Newton steps may take the curvature's positive part (linear, not quadratic, final
    # convergence), against 0.7 m between this end point and the optimum the stopping rule allows.
    np.testing.assert_allclose(sparse.positions, dense.positions, atol=1e-4)


def test_positive_part_keeps_each_blocks_nonnegative_eigenvalues() -> None:
    rng = np.random.default_rng(4)
    c11, c12, c22 = (rng.normal(size=400) for _ in range(3))
    c11[:5], c12[:5], c22[:5] = 0.0, 0.0, 0.0  # zero blocks stay zero
    p11, p12, p22 = solver.positive_part(c11, c12, c22)
    kinds = set()
    for k in range(c11.shape[0]):
        vals, vecs = np.linalg.eigh(np.array([[c11[k], c12[k]], [c12[k], c22[k]]]))
        kinds.add(int((vals >= 0).sum()))
        want = (vecs * np.maximum(vals, 0.0)) @ vecs.T
        got = np.array([[p11[k], p12[k]], [p12[k], p22[k]]])
        np.testing.assert_allclose(got, want, atol=1e-12)
    assert kinds == {0, 1, 2}  # negative definite, indefinite and positive semi-definite blocks


def test_positive_newton_steps_reach_a_lower_cost_in_fewer_iterations_than_exact_ones(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The network of the test above: exact Newton steps fail there (an indefinite curvature term);
    with the positive part the solve ends lower in fewer steps (36 against 44 measured)."""
    p, truth = _problem(350, seed=5)
    start = truth + np.random.default_rng(1).normal(0.0, 0.5, truth.shape)
    new = levenberg_marquardt(p, start, max_iterations=200)
    monkeypatch.setattr(solver, "positive_part", lambda c11, c12, c22: (c11, c12, c22))
    old = levenberg_marquardt(p, start, max_iterations=200)
    assert new.iterations < old.iterations
    assert new.cost < old.cost


def _max_relative_gap(asm: NormalAssembler, p: Problem, v: np.ndarray, PJ: sp.csr_matrix) -> float:
    """How far the assembled Gauss-Newton matrix at ``v`` is from scipy's products, relative."""
    e, J = solver.link_residuals(p, v)
    w = huber_weights(e, p.huber_k)
    got = _full(asm.pattern.csc(asm.gauss_newton(J, w, PJ, np.ones(PJ.shape[0]))))
    want = solver._normal(p, v)[0].toarray()
    return float(np.abs(got - want).max() / np.abs(want).max())


def _vanishing_link() -> tuple[Problem, NormalAssembler, sp.csr_matrix, np.ndarray, np.ndarray]:
    """An assembler located at the truth, the state there, and one where a link's two sensors
    sit on top of each other (its derivatives clipped to exactly zero)."""
    p, truth = _problem(350, seed=7)
    v = solver.initial_state(p, truth)
    _, J = solver.link_residuals(p, v)
    _, PJ, _ = solver.prior_rows(p, v)
    asm = NormalAssembler(p.n_state, J, PJ, p.links.tx, p.links.rx)
    moved = truth.copy()
    moved[p.links.tx[0]] = moved[p.links.rx[0]]
    v2 = solver.initial_state(p, moved)
    assert solver.link_residuals(p, v2)[1].count_nonzero() < J.count_nonzero()
    return p, asm, PJ, v, v2


def test_a_jacobian_entry_that_vanishes_keeps_the_solve_exact() -> None:
    p, asm, PJ, _, v2 = _vanishing_link()
    assert _max_relative_gap(asm, p, v2, PJ) <= 1e-12


def test_a_vanished_entry_then_the_full_pattern_again_stay_exact() -> None:
    # The reduced pattern is embedded in the located one (and remembered); the full one still matches.
    p, asm, PJ, v, v2 = _vanishing_link()
    for _ in range(2):
        assert _max_relative_gap(asm, p, v2, PJ) <= 1e-12
    assert _max_relative_gap(asm, p, v, PJ) <= 1e-12


@pytest.mark.parametrize("zeros", [False, True])
def test_the_whitened_jacobian_is_the_sparse_product_entry_for_entry(zeros: bool) -> None:
    """``whitened_position_jacobian`` builds ``diag(1/sigma) @ state_jacobian`` directly: the same
    entries in the same layout (each row's columns descending, exact zeros dropped), so that the
    solve's sums run in the same order and its iterates are bit for bit the same."""
    rng = np.random.default_rng(7)
    for seed in range(5):
        p, _ = _problem(30, seed)
        d_tx = rng.standard_normal((p.links.size, 2))
        if zeros:
            d_tx[rng.random(p.links.size) < 0.2] = 0.0  # clipped links: empty rows
            d_tx[rng.random(p.links.size) < 0.2, 1] = 0.0  # one zero derivative
        scale = 1.0 / p.sigma
        expected = sp.csr_matrix(sp.diags(scale) @ state_jacobian(d_tx, p.links))
        got = solver.whitened_position_jacobian(d_tx, p.links, scale)
        assert got.shape == expected.shape
        assert np.array_equal(got.indptr, expected.indptr)
        assert np.array_equal(got.indices, expected.indices)
        assert np.array_equal(got.data, expected.data)
        assert not np.any(got.data == 0.0)


def _counted(f: Callable[..., Any], name: str, calls: list[str]) -> Callable[..., Any]:
    def counted(*args: Any, **kwargs: Any) -> Any:
        calls.append(name)
        return f(*args, **kwargs)

    return counted


@pytest.mark.parametrize("offsets", [False, True])
def test_an_evaluation_builds_the_links_jacobian_only_when_asked(
    monkeypatch: pytest.MonkeyPatch, offsets: bool
) -> None:
    """A rejected step needs the cost only: the Jacobian is built at first use, as link_residuals'."""
    p, truth = _problem(120, seed=3, offsets=offsets, mode="separate" if offsets else "average")
    v = solver.initial_state(p, truth + np.random.default_rng(2).normal(0.0, 1.0, truth.shape))
    built: list[str] = []
    for name in ("whitened_position_jacobian", "state_jacobian"):
        monkeypatch.setattr(solver, name, _counted(getattr(solver, name), name, built))
    ev = solver._evaluate(p, v)
    assert built == []
    e, J = solver.link_residuals(p, v)
    assert np.array_equal(ev.e, e)
    assert ev.cost == solver.total_cost(p, v)  # which builds no Jacobian either
    got = ev.J
    assert ev.J is got
    assert len(built) == 2  # link_residuals' own and the evaluation's, once
    assert got.shape == J.shape
    assert (got != J).nnz == 0
