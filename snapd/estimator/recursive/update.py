"""Recursive least squares, the paper's eq. 11-14, as pure functions (filterpy-style).

Shapes: ``x`` (n,), ``P`` (n, n), ``z`` (m,), ``R`` (m, m), ``H`` (m, n). The paper writes the state
as ``s``; here it is ``x``. ``update`` is one step of eq. 11-14 for a measurement model linearized
as ``h(x) + H dx``; ``iterated_update`` relinearizes within the step (iterated EKF, Bell and
Cathey 1993), which is what a range or RSS model needs far from the truth. ``update_columns`` is
the same step for an ``H`` with few non-zero columns (a report touches four sensors), without
forming ``H``: O(n k) for the gain instead of O(n^2 m). ``LowRankCovariance`` keeps eq. 14's
down-dates as a thin factor ``W W'`` and applies them in blocks by a symmetric rank-k product on half
the matrix, so the O(n^2) part of every update runs at matrix-multiply speed instead of at memory
speed.

The stateful ``RecursiveEstimator`` (the daemon's, fed after every RSSI_REPORT) is in
``recursive.estimator``; it calls these functions.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import scipy.linalg as sla

from snapd.estimator.model import FloatArray, IntArray

# Up to this many coordinates the down-dates are folded without BLAS (see ``LowRankCovariance``).
SMALL_FOLD = 256

# LAPACK called directly for the per-report systems (m <= 6): ``numpy.linalg``'s wrappers (type
# checks, an errstate context) cost 5-6 us a call against about 1 us for the routine, and the
# recursive update makes about five such calls per report (docs/benchmarks.md, issue 12 item 8).
_gesv, _potrf, _trtri = sla.lapack.get_lapack_funcs(("gesv", "potrf", "trtri"), (np.zeros((1, 1)),))
(_gemm,) = sla.blas.get_blas_funcs(("gemm",), (np.zeros((1, 1)),))


def _solve_small(S: FloatArray, b: FloatArray) -> FloatArray:
    """``S^-1 b`` by LU with partial pivoting (LAPACK ``dgesv``, as ``numpy.linalg.solve``)."""
    _, _, x, info = _gesv(S, b)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return np.asarray(x, dtype=np.float64)


def _inv_small(A: FloatArray) -> FloatArray:
    """``A^-1`` (LAPACK ``dgesv`` against the identity, as ``numpy.linalg.inv``)."""
    return _solve_small(A, np.eye(A.shape[0]))


def _inv_cholesky(S: FloatArray) -> FloatArray:
    """``L^-1`` for ``S = L L'`` (LAPACK ``dpotrf`` and ``dtrtri``), lower triangular."""
    L, info = _potrf(S, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError("Matrix is not positive definite")
    Linv, info = _trtri(L, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("Singular matrix")
    return np.asarray(Linv, dtype=np.float64)


def gain(PHt: FloatArray, S: FloatArray) -> FloatArray:
    """Eq. 12, ``K = P H' S^-1``, from ``P H'`` (n, m) and ``S`` (m, m) symmetric positive definite.

    ``S`` is small (one report: m <= 6) and well conditioned (it contains R), so it is inverted
    once and applied from the right: a solve with the (m, n) right-hand side ``(P H')'`` costs far
    more for the same numbers (and scipy's Cholesky of so small a matrix costs more than numpy's
    inverse: docs/benchmarks.md).
    """
    S_inv = np.linalg.inv(S)
    return np.asarray(PHt @ (0.5 * (S_inv + S_inv.T)), dtype=np.float64)


def predict(x: FloatArray, P: FloatArray, Q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Time update of a random walk (moving sensors): the state is kept, ``P + Q``."""
    return x.copy(), P + Q


def update(
    x: FloatArray, P: FloatArray, z: FloatArray, R: FloatArray, H: FloatArray, hx: FloatArray | None = None
) -> tuple[FloatArray, FloatArray]:
    """One step of eq. 11-14; ``hx`` is the prediction ``h(x)`` (default ``H x``: a linear model).

    Returns the updated ``(x, P)``. The paper's eq. 11 reads ``z - H s``; for a non-linear model
    the innovation is ``z - h(s)`` with ``H`` its Jacobian at ``s`` (the extended form).
    """
    predicted = H @ x if hx is None else hx
    PHt = P @ H.T
    # (13) S = H P H' + R
    S = H @ PHt + R
    # (12) K = P H' S^-1   (S is small: inverted once and applied from the right, ``gain``)
    K = gain(PHt, S)
    # (11) s(k+1) = s(k) + K (z - h(s(k)))
    x_new = x + K @ (z - predicted)
    # (14) P(k+1) = (I - K H) P(k)
    P_new = P - K @ (H @ P)
    return x_new, 0.5 * (P_new + P_new.T)


def _iterate(
    Pcc: FloatArray,
    x0c: FloatArray,
    z: FloatArray,
    R: FloatArray,
    model: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    iterations: int,
    tol: float,
    rel_tol: float = 0.0,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The iterated-EKF loop on the columns the measurement touches: returns (w, H, S).

    Every iterate is kept as ``x_i = x + P[:, cols] w`` (the gain's column space), so the MAP cost
    ``(x_i - x)' P^-1 (x_i - x) = w' P[cols, cols] w`` plus the measurement term is cheap to
    evaluate; with more than one iteration each step is halved until that cost does not rise
    (a damped iterated EKF: plain Gauss-Newton oscillates on a range far from the prior). The loop
    stops once a step moves no coordinate by more than ``tol``, or by more than ``rel_tol`` times
    the smallest prior std among the touched coordinates. ``H`` and ``S`` are those at the last
    iterate (the model evaluated for the line search is reused as the next linearization). ``R``
    is the (m, m) measurement covariance or, for independent measurements, its diagonal (m,).
    """
    diagonal = R.ndim == 1
    Rinv = 1.0 / R if diagonal else _inv_small(R)
    if rel_tol > 0.0:
        # The tightest touched prior std from the few diagonal entries as Python floats (the same
        # value as numpy's minimum and square root, in fewer calls).
        positive = [v for v in Pcc.diagonal().tolist() if v > 0.0]
        if positive:
            tol = max(tol, rel_tol * math.sqrt(min(positive)))

    # ``ndarray.dot`` rather than ``@`` throughout: on these tiny operands the matmul ufunc's
    # dispatch costs about twice the product (docs/benchmarks.md, issue 12 item 8).
    def cost(wv: FloatArray, Pw: FloatArray, h: FloatArray) -> float:
        """The MAP cost at ``x + P w`` given ``Pw = P[cols, cols] w`` (computed for the iterate)."""
        r = z - h
        return float(wv.dot(Pw) + ((r * Rinv).dot(r) if diagonal else r.dot(Rinv).dot(r)))

    def innovation_cov(H: FloatArray) -> FloatArray:
        """(13) ``S = H P H' + R``."""
        S: FloatArray = H.dot(Pcc).dot(H.T)
        if diagonal:
            S.ravel()[:: S.shape[0] + 1] += R
            return S
        return np.asarray(S + R, dtype=np.float64)

    # At the first iterate ``w = 0`` and ``x_i = x``: its cost is the measurement term alone, its
    # right-hand side ``z - h(x)`` and a halved step ``t * direction`` (``0 + t d``, the same numbers).
    xi = x0c
    hx, H = model(xi)
    r0 = z - hx
    current = float((r0 * Rinv).dot(r0) if diagonal else r0.dot(Rinv).dot(r0))
    w = r0  # replaced at the first iterate (it is never read before)
    for it in range(max(iterations, 1)):
        # (13) S = H P H' + R at the current linearization point
        S = innovation_cov(H)
        # (11)-(12) K (z - h(x_i) - H (x - x_i)), with K = P H' S^-1 written as P H' u
        u = _solve_small(S, r0 if it == 0 else z - hx - H.dot(x0c - xi))
        direction = u.dot(H) if it == 0 else u.dot(H) - w
        if iterations <= 1:
            w = direction
            break
        t = 1.0
        while True:
            if t == 1.0:
                trial = direction if it == 0 else w + direction
            else:
                trial = t * direction if it == 0 else w + t * direction
            Pw = Pcc.dot(trial)
            x_trial = x0c + Pw
            h_trial, H_trial = model(x_trial)
            value = cost(trial, Pw, h_trial)
            if value <= current or t <= 1e-3:
                break
            t *= 0.5
        # The largest move as Python floats (abs and max are exact: numpy's reduction's value).
        step = max(map(abs, (x_trial - xi).tolist()), default=0.0)
        w, xi, hx, H, current = trial, x_trial, h_trial, H_trial, value
        if step < tol or it == iterations - 1:
            S = innovation_cov(H)
            break
    return w, H, S


def iterated_update(
    x: FloatArray,
    P: FloatArray,
    z: FloatArray,
    R: FloatArray,
    model: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    *,
    iterations: int = 5,
    tol: float = 1e-9,
) -> tuple[FloatArray, FloatArray]:
    """Eq. 11-14 relinearized within the step (iterated EKF, damped).

    ``model(x)`` returns ``(h(x), H(x))``. Iteration ``i`` linearizes at ``x_i`` and takes
    ``x_{i+1} = x + K_i (z - h(x_i) - H_i (x - x_i))`` (halved while the MAP cost rises); one
    iteration is exactly ``update``. The covariance is eq. 14 with the gain and Jacobian at the last
    iterate.
    """
    w, H, S = _iterate(P, x, z, R, model, iterations, tol)
    PHt = P @ H.T
    # (12) K = P H' S^-1
    K = gain(PHt, S)
    # (14) P = (I - K H) P = P - K (P H')'
    P_new = P - K @ PHt.T
    return x + P @ w, 0.5 * (P_new + P_new.T)


class LowRankCovariance:
    """``P = base - W W'`` with the down-dates of eq. 14 kept as one thin factor until ``max_rank``.

    Eq. 14's down-date is symmetric: ``K (P H')' = P H' S^-1 (P H')' = W W'`` with ``W = P H' L^-T``
    and ``S = L L'``. The factor's columns are folded into ``base`` every ``max_rank`` columns by
    one symmetric rank-k product (BLAS ``dsyrk``) on the lower triangle only: half the flops of
    a general product, and no asymmetry from round-off to repair. Only ``base``'s lower triangle
    is kept up to date (its upper triangle is stale). ``columns(idx)`` gives ``P[:, idx]`` in
    O(n (k + r)); ``downdate(W)`` records ``P -= W W'`` in O(n m); ``dense()`` is the full matrix.
    """

    def __init__(self, base: FloatArray, *, max_rank: int = 48) -> None:
        self.max_rank = max_rank
        self.base: FloatArray = np.zeros((0, 0))
        self._W: FloatArray = np.zeros((0, 0))
        self._rank = 0
        self.replace(base)

    @property
    def size(self) -> int:
        return int(self.base.shape[0])

    def _base_columns(self, idx: IntArray) -> FloatArray:
        """``base[:, idx]`` read from the lower triangle (rows above ``j`` come from row ``j``), F-ordered.

        A sensor's two coordinates (``2k``, ``2k + 1`` side by side in ``idx``, as the recursive
        estimator asks for them) are read together: their rows above the diagonal share every
        cache line, so the strided half of the read touches each line once instead of twice.
        """
        base = self.base
        out = np.empty((self.size, idx.shape[0]), order="F")
        cols = idx.tolist()
        c, last = 0, len(cols) - 1
        while c <= last:
            j = cols[c]
            if c < last and cols[c + 1] == j + 1 and j % 2 == 0:
                out[j:, c : c + 2] = base[j:, j : j + 2]
                out[:j, c : c + 2] = base[j : j + 2, :j].T
                out[j, c + 1] = base[j + 1, j]  # base[j, j + 1] is above the diagonal (stale)
                c += 2
                continue
            out[j:, c] = base[j:, j]
            out[:j, c] = base[j, :j]
            c += 1
        return out

    def columns(self, idx: IntArray) -> FloatArray:
        """``P[:, idx]`` (F-ordered): the lower triangle's columns less the pending factor's part,
        which one BLAS ``dgemm`` subtracts in place (no temporary of the (n, k) product)."""
        cols = self._base_columns(idx)
        if self._rank:
            W = self._W[:, : self._rank]
            cols = _gemm(-1.0, W, W[idx], beta=1.0, c=cols, trans_b=1, overwrite_c=1)
        return np.asarray(cols, dtype=np.float64)

    def column_parts(self, idx: IntArray) -> tuple[FloatArray, FloatArray]:
        """``base[:, idx]`` and the pending factor's rows ``W[idx]``: ``P[:, idx] = base[:, idx] -
        W W[idx]'``, for ``block_of`` and ``columns_dot``, which never form ``P[:, idx]``."""
        return self._base_columns(idx), self._W[idx, : self._rank]

    def block_of(self, idx: IntArray, parts: tuple[FloatArray, FloatArray]) -> FloatArray:
        """``P[idx][:, idx]`` from ``column_parts(idx)``."""
        base_cols, W_idx = parts
        return np.asarray(base_cols[idx] - W_idx.dot(W_idx.T), dtype=np.float64)

    def columns_dot(self, parts: tuple[FloatArray, FloatArray], B: FloatArray) -> FloatArray:
        """``P[:, idx] B`` from ``column_parts(idx)``: ``base[:, idx] B - W (W[idx]' B)``, whose
        product with the factor has B's few columns (one per measurement, and the step) instead of
        ``idx``'s eight (half the flops and no (n, k) temporary)."""
        base_cols, W_idx = parts
        out: FloatArray = base_cols.dot(B)
        if self._rank:
            out -= self._W[:, : self._rank].dot(W_idx.T.dot(B))
        return out

    def node_blocks(self) -> FloatArray:
        """The (n/2, 2, 2) diagonal blocks of ``P`` (per-sensor covariances) in O(n r), no fold."""
        k = np.arange(self.size // 2)
        b = np.empty((k.shape[0], 2, 2))
        b[:, 0, 0] = self.base[2 * k, 2 * k]
        b[:, 1, 1] = self.base[2 * k + 1, 2 * k + 1]
        b[:, 0, 1] = b[:, 1, 0] = self.base[2 * k + 1, 2 * k]
        if self._rank:
            W = self._W[:, : self._rank].reshape(-1, 2, self._rank)
            b -= np.einsum("nir,njr->nij", W, W)
        return b

    def add_diagonal(self, idx: IntArray, values: FloatArray) -> None:
        """``P[idx, idx] += values`` (process noise)."""
        self.base[idx, idx] += values

    def downdate(self, W: FloatArray) -> None:
        """``P -= W W'`` (eq. 14 as a symmetric down-date, ``W`` of shape (n, m))."""
        m = W.shape[1]
        if self._rank + m > self.max_rank:
            self.flush()
        if m > self.max_rank:
            self._fold(np.asfortranarray(W))
            return
        r = self._rank
        self._W[:, r : r + m] = W
        self._rank = r + m

    def flush(self) -> None:
        if self._rank:
            self._fold(self._W[:, : self._rank])
            self._rank = 0

    def _fold(self, W: FloatArray) -> None:
        if self.size <= SMALL_FOLD:
            # numpy's own loops, no BLAS: OpenBLAS threads a 100 x 100 product, and on a loaded
            # machine its threads wait for each other (docs/benchmarks.md).
            self.base -= np.einsum("ik,jk->ij", W, W)
            return
        sla.blas.dsyrk(-1.0, W, beta=1.0, c=self.base, lower=1, overwrite_c=1)

    def grow(self, variances: FloatArray) -> None:
        """Append coordinates with these prior variances, uncorrelated with the rest (one copy)."""
        self.flush()
        n, k = self.size, variances.shape[0]
        grown = np.zeros((n + k, n + k), order="F")
        grown[:n, :n] = self.base
        grown[np.arange(n, n + k), np.arange(n, n + k)] = variances
        self.base = grown
        self._W = np.zeros((n + k, self.max_rank), order="F")
        self._rank = 0

    def dense(self) -> FloatArray:
        self.flush()
        lower = np.tril(self.base)
        return np.asarray(lower + np.tril(self.base, -1).T, dtype=np.float64)

    def replace(self, base: FloatArray) -> None:
        """A new covariance (after a relinearization or a grown state), factors dropped."""
        self.base = np.asfortranarray(base, dtype=np.float64)  # no copy when F-ordered already
        self._W = np.zeros((self.base.shape[0], self.max_rank), order="F")
        self._rank = 0


def update_columns(
    x: FloatArray,
    P: LowRankCovariance,
    cols: IntArray,
    model: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
    z: FloatArray,
    R: FloatArray,
    *,
    iterations: int = 1,
    tol: float = 1e-9,
    rel_tol: float = 0.0,
) -> FloatArray:
    """``iterated_update`` for an ``H`` that is zero outside ``cols``; updates ``P`` in place.

    ``model(x_cols)`` takes the state restricted to ``cols`` and returns ``(h, H_cols)`` with
    ``H_cols`` of shape (m, len(cols)). Returns the new ``x``. With ``iterations=1`` this is
    exactly ``update`` (eq. 11-14) at the current state; ``tol`` and ``rel_tol`` as in
    ``iterated_update``'s loop (an absolute step, and a fraction of the smallest prior std). ``R``
    is (m, m), or its diagonal (m,) for independent measurements (the recursive estimator's links).
    """
    parts = P.column_parts(cols)  # P[:, cols] = base[:, cols] - W W[cols]', not formed
    w, Hc, S = _iterate(P.block_of(cols, parts), x[cols], z, R, model, iterations, tol, rel_tol)
    m = Hc.shape[0]
    # (12) and (14): P - K (P H')' = P - P H' S^-1 (P H')' = P - W W' with W = P H' L^-T, S = L L';
    # (11) x = x + K (z - h(x)) at the last linearization, kept as x + P H' u = x + P[:, cols] w.
    # Both from one product with P[:, cols]: W = P[:, cols] (H' L^-T) and the step P[:, cols] w.
    B = np.empty((cols.shape[0], m + 1))
    B[:, :m] = Hc.T.dot(_inv_cholesky(S).T)
    B[:, m] = w
    PB = P.columns_dot(parts, B)
    P.downdate(PB[:, :m])
    return np.asarray(x + PB[:, m], dtype=np.float64)
