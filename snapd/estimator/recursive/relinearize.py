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
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from snapd.estimator.batch import resampling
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

_potrf, _potri = sla.lapack.get_lapack_funcs(("potrf", "potri"), (np.zeros((1, 1)),))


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
    P : (2n, 2n) their covariance (offsets integrated out; zero rows for fixed coordinates), F-ordered
        and written in its lower triangle only (``_spd_inverse``), or None when not asked for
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


class _LinkSystem:
    """One relinearization's links, priors and unknowns: the objective, and its normal equations.

    Unknowns: the 2n positions in state order, then the offsets (merged: ``o_1..o_n``; separate:
    ``t_1..t_n, r_1..r_n``). Each link's Jacobian has non-zeros in its two positions' columns and,
    with offsets, its two offsets' columns (``cols``).
    """

    def __init__(
        self,
        book: LinkBook,
        state: FilterState,
        P_current: FloatArray | None,
        moving_idx: list[int],
        *,
        offsets: bool,
        offset_sigma_db: float,
        huber_k: float | None,
        mark: bool,
    ) -> None:
        n2 = state.x.shape[0]
        n = n2 // 2
        self.keys, self.zbar, var = book.static_links(state.index, mark=mark)
        self.u = np.array([state.index[k[0]] for k in self.keys], dtype=np.intp)
        self.v = np.array([state.index[k[1]] for k in self.keys], dtype=np.intp)
        ch = np.array([book.channel(k) for k in self.keys]).reshape(-1, 2)
        self.a, self.c = ch[:, 0], ch[:, 1]
        self.sd = np.sqrt(var)
        self.huber_k = huber_k
        self.merged = book.symmetric
        self.n2 = n2
        # Offset columns of each link (after the 2n position columns): merged o_u + o_v, else t_u + r_v.
        self.n_off = (n if self.merged else 2 * n) if offsets else 0
        self.off_u = 2 * n + self.u
        self.off_v = 2 * n + self.v if self.merged else 3 * n + self.v
        # The batch solve's prior on t_i and r_i; a merged o_i stands for t_i = r_i = o_i: twice.
        self.off_sigma = offset_sigma_db
        self.off_copies = 2.0 if self.merged else 1.0
        self.size = n2 + self.n_off
        self.free = np.concatenate([~state.fixed, np.ones(self.n_off, dtype=bool)])
        self._set_priors(state, P_current, moving_idx)
        cols = np.stack([2 * self.u, 2 * self.u + 1, 2 * self.v, 2 * self.v + 1], axis=1)
        if self.n_off:
            cols = np.concatenate([cols, self.off_u[:, None], self.off_v[:, None]], axis=1)
        self.cols = cols
        self.dense = self.size <= DENSE_LIMIT

    def _set_priors(self, state: FilterState, P_current: FloatArray | None, moving_idx: list[int]) -> None:
        """Gaussian priors on the positions: a diagonal, and a 2x2 block per moving sensor."""
        n2 = self.n2
        self.prior_mean = np.concatenate([state.prior_mean, np.zeros(self.n_off)])
        self.prior_diag = np.zeros(self.size)
        positive = state.prior_var > 0.0
        # Start priors are made up (a broad regularizer at the multilaterated admission point, not
        # information): at full strength they would hold a large network near its admission layout,
        # many weak springs that bend it (docs/estimation.md). Here they only keep the information
        # regular; anchors keep theirs.
        strength = np.where(state.anchored, 1.0, 1.0 / START_PRIOR_INFLATION)
        self.prior_diag[:n2][positive] = strength[positive] / state.prior_var[positive]
        # Moving sensors: their links are not pooled, so their current estimate and marginal
        # covariance are their prior.
        self.blocks: list[tuple[int, FloatArray]] = []
        for k in moving_idx:
            assert P_current is not None, "moving sensors need the current covariance"
            self.prior_diag[2 * k : 2 * k + 2] = 0.0
            block = P_current[2 * k : 2 * k + 2, 2 * k : 2 * k + 2]
            self.blocks.append(
                (2 * k, np.asarray(np.linalg.inv(block + 1e-12 * np.eye(2)), dtype=np.float64))
            )
            self.prior_mean[2 * k : 2 * k + 2] = state.x[2 * k : 2 * k + 2]

    def predict(self, s: FloatArray) -> RssLinks:
        """Eq. 1 for every link at the unknowns ``s`` (``model.rss_links``)."""
        pos = s[: self.n2].reshape(-1, 2)
        offset = s[self.off_u] + s[self.off_v] if self.n_off else None
        return rss_links(pos[self.u], pos[self.v], self.a, self.c, offset)

    def prior_cost(self, s: FloatArray) -> float:
        n2 = self.n2
        dp = s - self.prior_mean
        value = 0.5 * float(self.prior_diag[:n2] @ (dp[:n2] * dp[:n2]))
        for k, B in self.blocks:
            value += 0.5 * float(dp[k : k + 2] @ B @ dp[k : k + 2])
        if self.n_off:
            value += self.off_copies * huber_cost(s[n2:] / self.off_sigma, OFFSET_HUBER_K)
        return value

    def cost(self, s: FloatArray) -> float:
        """The objective in the batch solve's convention (``offsets``)."""
        return huber_cost(self.predict(s).residual(self.zbar) / self.sd, self.huber_k) + self.prior_cost(s)

    def normal(
        self, s: FloatArray, index: IntArray, n_out: int
    ) -> tuple[Matrix, FloatArray, FloatArray, FloatArray]:
        """The IRLS information ``J' W J`` plus the priors' and the gradient side (``J' W e`` minus
        the priors'), over the unknowns ``index`` maps to (-1: left out); with the whitened residuals
        and their IRLS weights."""
        ev = self.predict(s)
        e = ev.residual(self.zbar) / self.sd
        w = huber_weights(e, self.huber_k)
        g2 = ev.d_tx
        vals = np.stack([g2[:, 0], g2[:, 1], -g2[:, 0], -g2[:, 1]], axis=1)
        if self.n_off:
            vals = np.concatenate([vals, np.ones((len(self.keys), 2))], axis=1)
        vals = vals / self.sd[:, None]
        dp = s - self.prior_mean
        weighted = (vals * (w * e)[:, None]).reshape(-1)
        grad_full = np.bincount(self.cols.reshape(-1), weights=weighted, minlength=self.size).astype(
            np.float64
        )
        grad_full -= self.prior_diag * dp
        diag_full = self.prior_diag.copy()
        if self.n_off:
            o = s[self.n2 :] / self.off_sigma
            wo = huber_weights(o, OFFSET_HUBER_K)
            diag_full[self.n2 :] += self.off_copies * wo / self.off_sigma**2
            grad_full[self.n2 :] -= self.off_copies * wo * o / self.off_sigma
        for k, B in self.blocks:
            grad_full[k : k + 2] -= B @ dp[k : k + 2]
        A = self._information(vals, w, diag_full, index, n_out)
        grad = np.zeros(n_out)
        sel = index >= 0
        grad[index[sel]] = grad_full[sel]
        return A, grad, e, w

    def _information(
        self, vals: FloatArray, w: FloatArray, diag_full: FloatArray, index: IntArray, n_out: int
    ) -> Matrix:
        """``sum_l w_l J_l' J_l`` (rows ``vals``, whitened) plus the priors' diagonal and blocks."""
        width = self.cols.shape[1]
        rows_l = index[self.cols]
        r_idx = np.repeat(rows_l, width, axis=1).reshape(-1)
        c_idx = np.tile(rows_l, (1, width)).reshape(-1)
        v_all = ((w[:, None] * vals)[:, :, None] * vals[:, None, :]).reshape(-1)
        extra_r = [np.arange(self.size)]
        extra_c = [np.arange(self.size)]
        extra_v = [diag_full]
        for k, B in self.blocks:
            extra_r.append(np.array([k, k, k + 1, k + 1]))
            extra_c.append(np.array([k, k + 1, k, k + 1]))
            extra_v.append(B.reshape(-1))
        r_idx = np.concatenate([r_idx, index[np.concatenate(extra_r)]])
        c_idx = np.concatenate([c_idx, index[np.concatenate(extra_c)]])
        v_all = np.concatenate([v_all, np.concatenate(extra_v)])
        keep = (r_idx >= 0) & (c_idx >= 0)
        r_idx, c_idx, v_all = r_idx[keep], c_idx[keep], v_all[keep]
        if self.dense:
            flat = np.bincount(r_idx * n_out + c_idx, weights=v_all, minlength=n_out * n_out)
            return flat.reshape(n_out, n_out)
        return sp.csc_matrix((v_all, (r_idx, c_idx)), shape=(n_out, n_out))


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
    system = _LinkSystem(
        book,
        state,
        P_current,
        moving_idx,
        offsets=offsets,
        offset_sigma_db=offset_sigma_db,
        huber_k=huber_k,
        mark=covariance,
    )
    n2, n_off = system.n2, system.n_off
    s0 = np.concatenate([state.x if start is None else start, _offsets_of(state, n_off, book.symmetric)])
    s, current = _gauss_newton(system, s0, iterations)
    A_all, _g, e, w = system.normal(s, np.arange(system.size, dtype=np.intp), system.size)
    P = _position_covariance(A_all, n2, state.fixed) if covariance else None
    n = n2 // 2
    off = s[n2:]
    if not n_off:
        t_off = r_off = np.zeros(n)
    elif book.symmetric:
        t_off = r_off = off.copy()
    else:
        t_off, r_off = off[:n].copy(), off[n:].copy()
    unknowns = int((~state.fixed).sum()) + n_off
    return Relinearized(s[:n2].copy(), P, current, t_off, r_off, system.keys, w, e, unknowns)


def _gauss_newton(system: _LinkSystem, s: FloatArray, iterations: int) -> tuple[FloatArray, float]:
    """IRLS Gauss-Newton over the free unknowns, each step halved until the cost does not rise;
    returns the unknowns and their cost."""
    current = system.cost(s)
    free_idx = np.flatnonzero(system.free)
    to_free = np.full(system.size, -1, dtype=np.intp)
    to_free[free_idx] = np.arange(free_idx.shape[0])
    for _ in range(iterations):
        A, g, _e, _w = system.normal(s, to_free, free_idx.shape[0])
        step = np.zeros(system.size)
        step[free_idx] = _solve_spd(A, g)
        t = 1.0
        for _ in range(12):
            trial = s + t * step
            new = system.cost(trial)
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
    return s, current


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
    """Inverse of the (symmetric positive definite) information, lower triangle only, F-ordered.

    By Cholesky (LAPACK ``dpotrf`` and ``dpotri``): about n³ flops against the LU inverse's 2n³, and
    3x faster with one BLAS thread at n = 2000 (0.29-0.34 s against 0.86-0.91 s, docs/benchmarks.md,
    issue 12 item 8). Only the lower triangle is written (the upper one holds ``A``'s):
    ``LowRankCovariance`` reads no other. An information that is not positive definite in floating
    point falls back to numpy's LU inverse, and a singular one to the pseudo-inverse.
    """
    L, info = _potrf(A, lower=1, clean=0, overwrite_a=0)
    if info == 0:
        inv, info = _potri(L, lower=1, overwrite_c=1)
        if info == 0:
            return np.asarray(inv, dtype=np.float64)
    try:
        full = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        full = np.linalg.pinv(A)
        full = 0.5 * (full + full.T)
    return np.asarray(full.T, dtype=np.float64)


def bootstrap_inflation(
    book: LinkBook,
    state: FilterState,
    result: Relinearized,
    blocks: FloatArray,
    *,
    offsets: bool,
    offset_sigma_db: float,
    huber_k: float | None,
    replicates: int,
    iterations: int,
    seed: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """The batch report's residual bootstrap (``batch.resampling``) on a relinearized solve.

    The links' fitted means plus the solve's whitened residuals, resampled with random signs,
    scaled by ``sqrt(m / (m - p))`` and never weaker than the model's noise, are solved again from
    ``result`` (the relative frame's fixed coordinates stay put, so every replicate is in the frame).
    Returns per sensor (state order) the factor >= 1 on its 2x2 block of ``blocks`` whose 95 %
    ellipse holds its replicates' 95 % quantile (``resampling.calibrated``: the sensor's mean
    squared Mahalanobis distance over the block's rank times the pooled tail's factor), and the
    mean's degrees of freedom (replicates times rank). Sensors declared moving are not
    resampled: callers pass none.
    """
    system = _LinkSystem(
        book,
        state,
        None,
        [],
        offsets=offsets,
        offset_sigma_db=offset_sigma_db,
        huber_k=huber_k,
        mark=False,
    )
    n = state.x.shape[0] // 2
    factors, dofs = np.ones(n), np.zeros(n)
    m = result.residuals.shape[0]
    e = resampling.scaled_residuals(result.residuals, result.unknowns)
    if e is None or replicates <= 0 or len(system.keys) != m or blocks.shape[0] != n:
        return factors, dofs
    predicted = system.zbar - result.residuals * system.sd
    if not system.n_off:
        off = np.zeros(0)
    elif book.symmetric:
        off = result.tx_offset
    else:
        off = np.concatenate([result.tx_offset, result.rx_offset])
    s_hat = np.concatenate([result.x, off])
    scale = np.maximum(np.trace(blocks, axis1=1, axis2=2), 1e-300)
    rank = np.linalg.matrix_rank(blocks, tol=1e-12 * scale, hermitian=True)
    pinv = np.linalg.pinv(blocks, rcond=1e-9, hermitian=True)
    rng = np.random.default_rng(seed)
    distances: list[FloatArray] = []
    for _ in range(replicates):
        system.zbar = predicted + resampling.resampled(rng, e) * system.sd
        s, _cost = _gauss_newton(system, s_hat, iterations)
        if not np.all(np.isfinite(s)):
            continue
        d = (s[: 2 * n] - s_hat[: 2 * n]).reshape(n, 2)
        distances.append(np.einsum("ni,nij,nj->n", d, pinv, d))
    if not distances:
        return factors, dofs
    factors, _tail = resampling.calibrated(np.stack(distances), rank)
    has = rank > 0
    dofs[has] = len(distances) * rank[has]
    return factors, dofs
