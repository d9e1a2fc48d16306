"""Relinearization of the recursive estimator: robust Gauss-Newton on its link means and priors.

Minimizes ``sum_l rho(e_l) + sum_i rho_o(o_i / sigma_o) + (x - prior)' Lp (x - prior) / 2`` over the
free coordinates (the relative frame's fixed ones stay put) and, when asked, per-node offsets, where
``e_l = (zbar_l - h_l) / sqrt(var_l)`` is link l's whitened residual (``var_l`` the honest variance
of its mean: static floor + fast / k), ``rho`` Huber's loss (k 1.345, the batch solve's default;
plain least squares without it) and ``rho_o`` the robust prior on offsets (``offsets``: Huber, k 0.5
in units of ``offset_sigma_db``, the batch solve's prior). The cost is in the batch solve's
convention (``offsets``). Sensors
declared moving carry their current estimate and marginal covariance as their prior (their links are
not pooled, so nothing else remembers them). IRLS weights are re-evaluated at every iteration.

Offsets follow the core's model ``s = c + t_i + r_j + a log10 d``: where both directions are merged
only ``t_i + r_i`` is visible, and one offset per sensor ``o_i = (t_i + r_i) / 2`` enters a link as
``o_u + o_v``; with separate directions ``t_i`` and ``r_i`` are estimated on their own.

Returns the MAP state and, when asked, the covariance of the positions at it: the inverse of the
(IRLS-weighted) information with the offsets integrated out (Schur complement), i.e. the covariance
the filter would hold had it been linearized there all along.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from snapd.estimator.limits import DENSE_LIMIT
from snapd.estimator.model import FloatArray, IntArray, RssLinks, rss_links
from snapd.estimator.offsets import OFFSET_HUBER_K, OFFSET_SIGMA_DB
from snapd.estimator.recursive.links import LinkBook, LinkKey
from snapd.estimator.robust import huber_cost, huber_weights

BoolArray: TypeAlias = npt.NDArray[np.bool_]

Matrix: TypeAlias = "FloatArray | sp.csc_matrix"

# The start priors' variance is multiplied by this in a relinearization (std x 100).
START_PRIOR_INFLATION = 1e4
# Gauss-Newton stops when a step gains less than this share of the cost (IRLS converges linearly:
# 1e-12 ran restarts to their iteration limit for changes far below a millimetre).
GN_RELATIVE_TOL = 1e-8


@dataclass(frozen=True, slots=True)
class FilterState:
    """What a relinearization starts from: the recursive estimator's state, in state order.

    Attributes
    ----------
    index : sensor id -> its index in the state (positions ``2 k``, ``2 k + 1``)
    x : (2n,) positions
    fixed : (2n,) coordinates the relative frame holds (they stay put)
    prior_mean, prior_var : (2n,) the priors on each coordinate (variance 0: none)
    anchored : (2n,) coordinates whose prior is an anchor's (kept at full strength)
    tx_offset, rx_offset : (n,) the offsets held since the last relinearization
    """

    index: Mapping[int, int]
    x: FloatArray
    fixed: BoolArray
    prior_mean: FloatArray
    prior_var: FloatArray
    anchored: BoolArray
    tx_offset: FloatArray
    rx_offset: FloatArray


@dataclass(frozen=True, slots=True)
class Relinearized:
    """The outcome of one relinearization.

    Attributes
    ----------
    x : (2n,) positions in state order
    P : (2n, 2n) their covariance (offsets integrated out; zero rows for fixed coordinates), or
        None when not asked for
    cost : the robust objective at ``x`` (the batch solve's convention, ``offsets``: ``sum e^2 / 2``
        for least squares), for comparing starts and the likelihood-ratio test on offsets
    tx_offset, rx_offset : (n,) offsets in state order (zero without offsets; equal to each other,
        ``o_i``, where the directions are merged)
    keys : the links solved, with ``weights`` (their IRLS weights) and ``residuals`` (whitened)
    unknowns : coordinates and offsets estimated (for the residual variance factor)
    """

    x: FloatArray
    P: FloatArray | None
    cost: float
    tx_offset: FloatArray
    rx_offset: FloatArray
    keys: list[LinkKey]
    weights: FloatArray
    residuals: FloatArray
    unknowns: int


def solve(
    book: LinkBook,
    state: FilterState,
    P_current: FloatArray | None,
    moving_idx: list[int],
    *,
    start: FloatArray | None = None,
    offsets: bool = False,
    offset_sigma_db: float = OFFSET_SIGMA_DB,
    huber_k: float | None = None,
    covariance: bool = True,
    iterations: int = 15,
) -> Relinearized:
    """The relinearized solve of ``book``'s links from ``start`` (default: the state's positions and
    offsets); ``P_current`` is the current covariance, needed for the moving sensors' priors."""
    n2 = state.x.shape[0]
    n = n2 // 2
    keys, zbar, var = book.static_links(state.index, mark=covariance)
    m = len(keys)
    u = np.array([state.index[k[0]] for k in keys], dtype=np.intp)
    v = np.array([state.index[k[1]] for k in keys], dtype=np.intp)
    ch = np.array([book.channel(k) for k in keys]).reshape(-1, 2)
    a, c = ch[:, 0], ch[:, 1]
    sd = np.sqrt(var)
    merged = book.symmetric
    # Offset columns of each link (after the 2n position columns): merged o_u + o_v, else t_u + r_v.
    n_off = (n if merged else 2 * n) if offsets else 0
    if merged:
        off_u, off_v = 2 * n + u, 2 * n + v
    else:
        off_u, off_v = 2 * n + u, 3 * n + v
    # The batch solve's prior on t_i and r_i; a merged o_i stands for t_i = r_i = o_i, so it counts twice.
    off_sigma = offset_sigma_db
    off_copies = 2.0 if merged else 1.0
    size = n2 + n_off

    free = np.concatenate([~state.fixed, np.ones(n_off, dtype=bool)])
    prior_mean = np.concatenate([state.prior_mean, np.zeros(n_off)])
    prior_diag = np.zeros(size)
    positive = state.prior_var > 0.0
    # Start priors are made up (a broad regularizer at the multilaterated admission point, not
    # information): kept at full strength they would hold a large network near its admission layout,
    # a thousand weak springs that bend it (N = 1000: 17 m instead of 1.8 m). Here they only keep the
    # information regular; anchors keep theirs.
    strength = np.where(state.anchored, 1.0, 1.0 / START_PRIOR_INFLATION)
    prior_diag[:n2][positive] = strength[positive] / state.prior_var[positive]
    blocks: list[tuple[int, FloatArray]] = []
    for k in moving_idx:
        assert P_current is not None, "moving sensors need the current covariance"
        prior_diag[2 * k : 2 * k + 2] = 0.0
        block = P_current[2 * k : 2 * k + 2, 2 * k : 2 * k + 2]
        blocks.append((2 * k, np.asarray(np.linalg.inv(block + 1e-12 * np.eye(2)), dtype=np.float64)))
        prior_mean[2 * k : 2 * k + 2] = state.x[2 * k : 2 * k + 2]
    # The Jacobian's non-zero columns per link: its two positions, then its two offsets.
    cols = np.stack([2 * u, 2 * u + 1, 2 * v, 2 * v + 1], axis=1)
    if n_off:
        cols = np.concatenate([cols, off_u[:, None], off_v[:, None]], axis=1)
    width = cols.shape[1]
    dense = size <= DENSE_LIMIT

    def predict(s: FloatArray) -> RssLinks:
        pos = s[:n2].reshape(-1, 2)
        return rss_links(pos[u], pos[v], a, c, s[off_u] + s[off_v] if n_off else None)

    def prior_cost(s: FloatArray) -> float:
        dp = s - prior_mean
        value = 0.5 * float(prior_diag[:n2] @ (dp[:n2] * dp[:n2]))
        for k, B in blocks:
            value += 0.5 * float(dp[k : k + 2] @ B @ dp[k : k + 2])
        if n_off:
            value += off_copies * huber_cost(s[n2:] / off_sigma, OFFSET_HUBER_K)
        return value

    def cost(s: FloatArray) -> float:
        return huber_cost(predict(s).residual(zbar) / sd, huber_k) + prior_cost(s)

    def normal(
        s: FloatArray, index: IntArray, n_out: int
    ) -> tuple[Matrix, FloatArray, FloatArray, FloatArray]:
        """Information and gradient (``J' W e`` minus the priors') over the coordinates ``index``
        maps to (-1: left out), with the residuals and IRLS weights."""
        ev = predict(s)
        e = ev.residual(zbar) / sd
        w = huber_weights(e, huber_k)
        g2 = ev.d_tx
        vals = np.stack([g2[:, 0], g2[:, 1], -g2[:, 0], -g2[:, 1]], axis=1)
        if n_off:
            vals = np.concatenate([vals, np.ones((m, 2))], axis=1)
        vals = vals / sd[:, None]
        dp = s - prior_mean
        weighted = (vals * (w * e)[:, None]).reshape(-1)
        grad_full = np.bincount(cols.reshape(-1), weights=weighted, minlength=size).astype(np.float64)
        grad_full -= prior_diag * dp
        diag_full = prior_diag.copy()
        if n_off:
            o = s[n2:] / off_sigma
            wo = huber_weights(o, OFFSET_HUBER_K)
            diag_full[n2:] += off_copies * wo / off_sigma**2
            grad_full[n2:] -= off_copies * wo * o / off_sigma
        rows_l = index[cols]
        r_idx = np.repeat(rows_l, width, axis=1).reshape(-1)
        c_idx = np.tile(rows_l, (1, width)).reshape(-1)
        v_all = ((w[:, None] * vals)[:, :, None] * vals[:, None, :]).reshape(-1)
        extra_r = [np.arange(size)]
        extra_c = [np.arange(size)]
        extra_v = [diag_full]
        for k, B in blocks:
            grad_full[k : k + 2] -= B @ dp[k : k + 2]
            bi = np.array([k, k, k + 1, k + 1])
            bj = np.array([k, k + 1, k, k + 1])
            extra_r.append(bi)
            extra_c.append(bj)
            extra_v.append(B.reshape(-1))
        er = index[np.concatenate(extra_r)]
        ec = index[np.concatenate(extra_c)]
        r_idx = np.concatenate([r_idx, er])
        c_idx = np.concatenate([c_idx, ec])
        v_all = np.concatenate([v_all, np.concatenate(extra_v)])
        keep = (r_idx >= 0) & (c_idx >= 0)
        r_idx, c_idx, v_all = r_idx[keep], c_idx[keep], v_all[keep]
        A: Matrix
        if dense:
            A = np.bincount(r_idx * n_out + c_idx, weights=v_all, minlength=n_out * n_out).reshape(
                n_out, n_out
            )
        else:
            A = sp.csc_matrix((v_all, (r_idx, c_idx)), shape=(n_out, n_out))
        grad = np.zeros(n_out)
        sel = index >= 0
        grad[index[sel]] = grad_full[sel]
        return A, grad, e, w

    s = np.concatenate([state.x if start is None else start, _offsets_of(state, n_off, merged)])
    current = cost(s)
    free_idx = np.flatnonzero(free)
    to_free = np.full(size, -1, dtype=np.intp)
    to_free[free_idx] = np.arange(free_idx.shape[0])
    for _ in range(iterations):
        A, g, _e, _w = normal(s, to_free, free_idx.shape[0])
        step = np.zeros(size)
        step[free_idx] = _solve_spd(A, g)
        t = 1.0
        for _ in range(12):
            trial = s + t * step
            new = cost(trial)
            if new <= current:
                break
            t *= 0.5
        else:
            break
        s, previous, current = trial, current, new
        if float(np.max(np.abs(t * step))) < 1e-7 or previous - current <= GN_RELATIVE_TOL * max(
            previous, 1.0
        ):
            break
    A_all, _g, e, w = normal(s, np.arange(size, dtype=np.intp), size)
    P = _position_covariance(A_all, n2, state.fixed) if covariance else None
    off = s[n2:]
    if not n_off:
        t_off = r_off = np.zeros(n)
    elif merged:
        t_off = r_off = off.copy()
    else:
        t_off, r_off = off[:n].copy(), off[n:].copy()
    unknowns = int((~state.fixed).sum()) + n_off
    return Relinearized(s[:n2].copy(), P, current, t_off, r_off, keys, w, e, unknowns)


def _solve_spd(A: Matrix, g: FloatArray) -> FloatArray:
    """The Gauss-Newton step ``A^-1 g`` (dense or sparse information)."""
    if isinstance(A, np.ndarray):
        try:
            return np.asarray(np.linalg.solve(A, g), dtype=np.float64)
        except np.linalg.LinAlgError:
            return np.asarray(np.linalg.lstsq(A, g, rcond=None)[0], dtype=np.float64)
    try:
        return np.asarray(spla.splu(sp.csc_matrix(A)).solve(g), dtype=np.float64)
    except RuntimeError:  # exactly singular: a sensor without information (cannot happen with priors)
        return np.asarray(np.linalg.lstsq(A.toarray(), g, rcond=None)[0], dtype=np.float64)


def _offsets_of(state: FilterState, n_off: int, merged: bool) -> FloatArray:
    if not n_off:
        return np.zeros(0)
    if merged:
        return np.asarray(state.tx_offset, dtype=np.float64).copy()
    return np.concatenate([state.tx_offset, state.rx_offset])


def _position_covariance(A: Matrix, n2: int, fixed: npt.NDArray[np.bool_]) -> FloatArray:
    """The positions' block of ``A^-1`` (offsets eliminated by the Schur complement); fixed rows 0."""
    if isinstance(A, np.ndarray):
        App = A[:n2, :n2].copy()
        if A.shape[0] > n2:
            App -= A[:n2, n2:] @ np.linalg.solve(A[n2:, n2:], A[n2:, :n2])
    else:
        A = sp.csr_matrix(A)
        App = A[:n2, :n2].toarray()
        if A.shape[0] > n2:
            Aop = sp.csc_matrix(A[n2:, :n2])
            Aoo_inv = np.linalg.inv(A[n2:, n2:].toarray())
            X = np.asarray((Aop.T @ Aoo_inv.T).T)
            App -= np.asarray(Aop.T @ X)
    fixed_idx = np.flatnonzero(fixed)
    # Fixed coordinates decoupled (unit diagonal) so that one inverse of the full size serves; their
    # rows and columns are zeroed afterwards (few of them: no copy of the free block is needed).
    App[fixed_idx, :] = 0.0
    App[:, fixed_idx] = 0.0
    App[fixed_idx, fixed_idx] = 1.0
    P = _spd_inverse(App)
    P[fixed_idx, :] = 0.0
    P[:, fixed_idx] = 0.0
    return P


def _spd_inverse(A: FloatArray) -> FloatArray:
    """Inverse of the (symmetric positive definite) information; pseudo-inverse if singular.

    numpy's LU inverse: scipy's LAPACK potri measured 15 ms on a 14 x 14 matrix here (thread
    start-up in its BLAS), a thousand times numpy's, and several times slower than numpy's inverse on
    large ones whenever the machine is loaded (its BLAS threads contend). Returned F-ordered (the
    transpose of the symmetric C-ordered inverse, no copy) for ``LowRankCovariance``, which reads
    its lower triangle only: no symmetrizing pass is needed.
    """
    try:
        inv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(A)
        inv = 0.5 * (inv + inv.T)
    return np.asarray(inv.T, dtype=np.float64)
