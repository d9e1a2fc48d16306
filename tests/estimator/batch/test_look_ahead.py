"""The batch solve's look-ahead factorizations: solves on the threads, of matrices handed over
ahead, return the same bits as one factorization after the other, and so does a whole solve."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from snapd.estimator import Calibration
from snapd.estimator.batch import normal_equations, solver
from snapd.estimator.batch.normal_equations import LinearSolver, upper_of
from snapd.estimator.batch.solver import Problem, levenberg_marquardt
from snapd.estimator.bidirectional import links_for
from snapd.estimator.limits import DENSE_LIMIT
from snapd.estimator.model import link_channel
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)


def _problem(n: int, seed: int) -> tuple[Problem, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 5.0 * np.sqrt(n), rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng, max_range_m=14.0)
    links = links_for(meas, "average")
    channel = link_channel(links, CAL, meas.node_ids)
    return Problem(links, channel, solver.rss_sigma(links, CAL.sigma_db)), truth


def _damped_matrices(count: int) -> tuple[normal_equations.UpperMatrix, list[np.ndarray], np.ndarray]:
    """One pattern, ``count`` damped normal matrices on it and a right-hand side."""
    p, truth = _problem(300, seed=4)
    v = solver.initial_state(p, truth + np.random.default_rng(2).normal(0.0, 1.0, truth.shape))
    A, g, _, _ = solver._normal(p, v)
    d = A.diagonal()
    pattern, _ = upper_of(sp.csr_matrix(A + sp.diags(d)))
    datas = []
    for lam in np.geomspace(1e-4, 10.0, count):
        other, data = upper_of(sp.csr_matrix(A + sp.diags(lam * (d + 1e-9 * d.mean()))))
        assert np.array_equal(other.keys, pattern.keys)
        datas.append(data)
    return pattern, datas, np.asarray(g, dtype=np.float64)


@pytest.fixture
def looking_ahead(monkeypatch: pytest.MonkeyPatch) -> None:
    """Look ahead on small problems too, and whatever the machine's load."""
    monkeypatch.setattr(normal_equations, "LOOK_AHEAD_MIN_UNKNOWNS", 0)
    monkeypatch.setattr(normal_equations, "idle_processor", lambda: True)


@pytest.mark.usefixtures("looking_ahead")
def test_solves_with_factorizations_ahead_equal_solves_one_after_the_other() -> None:
    pattern, datas, g = _damped_matrices(6)
    plain = LinearSolver()
    want = [plain.solve(pattern, data, g) for data in datas]
    ahead = LinearSolver()
    got = []
    # Each solve hands over the next two matrices; the third is asked for without a look-ahead,
    # the fifth out of turn (its look-ahead dropped and done anew).
    for k, data in enumerate(datas):
        later = [] if k == 2 else datas[k + 1 : k + 3]
        got.append(ahead.solve(pattern, data, g, later))
    ahead.close()
    for x, y in zip(got, want, strict=True):
        assert np.array_equal(x, y)
    assert ahead._count <= normal_equations.MAX_FACTORIZATIONS


@pytest.mark.usefixtures("looking_ahead")
def test_a_zero_pivot_ahead_is_a_linalg_error() -> None:
    n = 700
    M = sp.csr_matrix(sp.block_diag([sp.csr_matrix(np.ones((2, 2))), sp.identity(n - 2)]))
    upper, data = upper_of(M)
    ldl = LinearSolver()
    with pytest.raises(np.linalg.LinAlgError):
        ldl.solve(upper, data, np.ones(n), [data * 2.0])
    ldl.close()


def test_a_solve_with_look_ahead_is_the_same_solve(monkeypatch: pytest.MonkeyPatch) -> None:
    p, truth = _problem(350, seed=5)
    assert p.n_state > DENSE_LIMIT
    start = truth + np.random.default_rng(1).normal(0.0, 2.0, truth.shape)
    monkeypatch.setattr(normal_equations, "idle_processor", lambda: False)
    plain = levenberg_marquardt(p, start, max_iterations=200)
    monkeypatch.setattr(normal_equations, "LOOK_AHEAD_MIN_UNKNOWNS", 0)
    monkeypatch.setattr(normal_equations, "idle_processor", lambda: True)
    submitted: list[int] = []
    submit = LinearSolver._submit

    def counted(self: LinearSolver, upper: normal_equations.UpperMatrix, data: np.ndarray) -> object:
        submitted.append(1)
        return submit(self, upper, data)

    monkeypatch.setattr(LinearSolver, "_submit", counted)
    ahead = levenberg_marquardt(p, start, max_iterations=200)
    assert len(submitted) > ahead.iterations  # the matrices asked for and those ahead, on the threads
    assert ahead.iterations == plain.iterations
    assert np.array_equal(ahead.positions, plain.positions)
    assert ahead.cost == plain.cost


def test_no_look_ahead_on_a_busy_machine(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(normal_equations, "idle_processor", lambda: False)
    pattern, _, _ = _damped_matrices(1)
    monkeypatch.setattr(normal_equations, "LOOK_AHEAD_MIN_UNKNOWNS", 0)
    assert not LinearSolver().looks_ahead(pattern)
