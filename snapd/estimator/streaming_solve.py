"""Relinearization of the recursive estimator: Gauss-Newton on its link means and priors.

Minimizes ``sum_l (zbar_l - h_l(x))^2 / var_l + sum (x - prior)^2 / prior_var`` over the free
coordinates (the relative frame's fixed ones stay put), where ``var_l`` is the honest variance of
link l's mean (static floor + fast / k). Sensors declared moving carry their current estimate and
marginal covariance as their prior (their links are not pooled, so nothing else remembers them).
Returns the MAP state and the inverse information at it: the covariance the filter would hold had
it been linearized there all along.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from snapd.estimator.model import LN10, MIN_DISTANCE_M, FloatArray

if TYPE_CHECKING:
    from snapd.estimator.streaming import RecursiveEstimator


def gauss_newton(
    est: RecursiveEstimator,
    P_current: FloatArray | None,
    moving_idx: list[int],
    *,
    start: FloatArray | None = None,
    iterations: int = 15,
) -> tuple[FloatArray, FloatArray, float]:
    """(x, P, cost) of the relinearized solve from ``start`` (default: the current state)."""
    n2 = est.x.shape[0]
    keys, zbar, var = est.book.static_links(est.index)
    u = np.array([est.index[k[0]] for k in keys], dtype=np.intp)
    v = np.array([est.index[k[1]] for k in keys], dtype=np.intp)
    ch = np.array([est.book.channel(k) for k in keys]).reshape(-1, 2)
    a, c = ch[:, 0], ch[:, 1]
    w = 1.0 / var
    free = ~est.fixed
    prior_info = sp.lil_matrix((n2, n2))
    prior_mean = est.prior_mean.copy()
    diag = np.where(est.prior_var > 0.0, 1.0 / np.where(est.prior_var > 0.0, est.prior_var, 1.0), 0.0)
    for k in moving_idx:
        diag[2 * k : 2 * k + 2] = 0.0
    prior_info.setdiag(diag)
    for k in moving_idx:
        assert P_current is not None, "moving sensors need the current covariance"
        block = P_current[2 * k : 2 * k + 2, 2 * k : 2 * k + 2]
        prior_info[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = np.linalg.inv(block + 1e-12 * np.eye(2))
        prior_mean[2 * k : 2 * k + 2] = est.x[2 * k : 2 * k + 2]
    Lp = sp.csr_matrix(prior_info)

    def residuals(x: FloatArray) -> tuple[FloatArray, sp.csr_matrix]:
        pos = x.reshape(-1, 2)
        diff = pos[u] - pos[v]
        d2 = np.einsum("ij,ij->i", diff, diff)
        clipped = d2 < MIN_DISTANCE_M**2
        d2c = np.where(clipped, MIN_DISTANCE_M**2, d2)
        h = c + a * 0.5 * np.log10(d2c)
        g = diff * np.where(clipped, 0.0, a / LN10 / d2c)[:, None]
        m = len(keys)
        rows = np.repeat(np.arange(m), 4)
        cols = np.stack([2 * u, 2 * u + 1, 2 * v, 2 * v + 1], axis=1).reshape(-1)
        vals = np.stack([g[:, 0], g[:, 1], -g[:, 0], -g[:, 1]], axis=1).reshape(-1)
        return zbar - h, sp.csr_matrix((vals, (rows, cols)), shape=(m, n2))

    def cost(x: FloatArray) -> float:
        r, _ = residuals(x)
        dp = x - prior_mean
        return float((w * r * r).sum() + dp @ (Lp @ dp))

    x = (est.x if start is None else start).copy()
    current = cost(x)
    free_idx = np.flatnonzero(free)
    for _ in range(iterations):
        r, J = residuals(x)
        JW = sp.csr_matrix(J.T.multiply(w))
        A_sparse = sp.csc_matrix((JW @ J + Lp)[free_idx][:, free_idx])
        g_full = JW @ r - Lp @ (x - prior_mean)
        try:
            step_free = spla.splu(A_sparse).solve(g_full[free])
        except RuntimeError:  # exactly singular: a sensor without information (cannot happen with priors)
            step_free = np.linalg.lstsq(A_sparse.toarray(), g_full[free], rcond=None)[0]
        step = np.zeros(n2)
        step[free] = step_free
        t = 1.0
        for _ in range(12):
            trial = x + t * step
            new = cost(trial)
            if new <= current:
                break
            t *= 0.5
        else:
            break
        x, previous, current = trial, current, new
        if float(np.max(np.abs(t * step))) < 1e-7 or previous - current <= 1e-12 * max(previous, 1.0):
            break
    r, J = residuals(x)
    JW = sp.csr_matrix(J.T.multiply(w))
    A = (JW @ J + Lp).toarray()[np.ix_(free, free)]
    P = np.zeros((n2, n2))
    P[np.ix_(free, free)] = _spd_inverse(A)
    return x, P, current


def _spd_inverse(A: FloatArray) -> FloatArray:
    """Inverse of the (symmetric positive definite) information, symmetrized; pseudo-inverse if singular.

    numpy's LU inverse: scipy's LAPACK potri measured 15 ms on a 14 x 14 matrix here (thread
    start-up in its BLAS), a thousand times numpy's, and no faster on large ones.
    """
    try:
        inv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(A)
    return np.asarray(0.5 * (inv + inv.T), dtype=np.float64)
