"""The recursive update as it was before issue 12 item 8's session 6 speed work (commit 7ef98b2),
kept verbatim as the reference the faster path must equal: ``LowRankCovariance``, the iterated
update on the touched columns, the link model and the covariance's LU inverse.

Only the names and the diagonal ``R`` (which the estimator now passes as a vector) are adapted.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg as sla

from snapd.estimator.model import FloatArray, IntArray, rss_links
from snapd.estimator.recursive.estimator import RecursiveEstimator
from snapd.estimator.recursive.links import LinkKey
from snapd.estimator.recursive.update import SMALL_FOLD, _inv_cholesky, _inv_small, _solve_small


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
    iterate (the model evaluated for the line search is reused as the next linearization).
    """
    Rinv = _inv_small(R)
    if rel_tol > 0.0:
        d = Pcc.diagonal()
        positive = d[d > 0.0]
        if positive.size:
            tol = max(tol, rel_tol * float(np.sqrt(positive.min())))

    def cost(wv: FloatArray, h: FloatArray) -> float:
        r = z - h
        return float(wv @ Pcc @ wv + r @ Rinv @ r)

    w = np.zeros(x0c.shape[0])
    xi = x0c
    hx, H = model(xi)
    current = cost(w, hx)
    for it in range(max(iterations, 1)):
        # (13) S = H P H' + R at the current linearization point
        S = H @ Pcc @ H.T + R
        # (11)-(12) K (z - h(x_i) - H (x - x_i)), with K = P H' S^-1 written as P H' u
        u = _solve_small(S, z - hx - H @ (x0c - xi))
        direction = H.T @ u - w
        if iterations <= 1:
            w = w + direction
            break
        t = 1.0
        while True:
            trial = w + t * direction
            x_trial = x0c + Pcc @ trial
            h_trial, H_trial = model(x_trial)
            value = cost(trial, h_trial)
            if value <= current or t <= 1e-3:
                break
            t *= 0.5
        step = float(np.abs(x_trial - xi).max()) if w.size else 0.0
        w, xi, hx, H, current = trial, x_trial, h_trial, H_trial, value
        if step < tol or it == iterations - 1:
            S = H @ Pcc @ H.T + R
            break
    return w, H, S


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
        """``base[:, idx]`` read from the lower triangle (rows above ``j`` come from row ``j``)."""
        out = np.empty((self.size, idx.shape[0]))
        for c, j in enumerate(idx.tolist()):
            out[j:, c] = self.base[j:, j]
            out[:j, c] = self.base[j, :j]
        return out

    def columns(self, idx: IntArray) -> FloatArray:
        cols = self._base_columns(idx)
        if self._rank:
            W = self._W[:, : self._rank]
            cols -= W @ W[idx].T
        return cols

    def block(self, idx: IntArray) -> FloatArray:
        """``P[idx][:, idx]``."""
        return self.columns(idx)[idx]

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
    ``iterated_update``'s loop (an absolute step, and a fraction of the smallest prior std).
    """
    if R.ndim == 1:
        R = np.diag(R)  # the estimator passes independent links' variances
    Pc = P.columns(cols)  # P[:, cols], (n, k)
    w, Hc, S = _iterate(Pc[cols], x[cols], z, R, model, iterations, tol, rel_tol)
    PHt = Pc @ Hc.T
    # (12) and (14): P - K (P H')' = P - P H' S^-1 (P H')' = P - W W' with W = P H' L^-T, S = L L'
    P.downdate(PHt @ _inv_cholesky(S).T)
    # (11) x = x + K (z - h(x)) at the last linearization, kept as x + P H' u
    return np.asarray(x + Pc @ w, dtype=np.float64)


def link_model(
    self: RecursiveEstimator, keys: list[LinkKey], nodes: list[int]
) -> Callable[[FloatArray], tuple[FloatArray, FloatArray]]:
    """Eq. 1 and its Jacobian for these links (``model.rss_links``), as a function of the state
    restricted to the columns of ``nodes`` (state indices, two columns each), dense."""
    local = {k: i for i, k in enumerate(nodes)}
    lu = np.array([local[self.index[key[0]]] for key in keys], dtype=np.intp)
    lv = np.array([local[self.index[key[1]]] for key in keys], dtype=np.intp)
    ch = np.array([self.channel(key) for key in keys], dtype=np.float64).reshape(-1, 2)
    a, c = ch[:, 0], ch[:, 1]
    m, width = len(keys), 2 * len(nodes)
    # Where each link's four derivatives (x and y of its ends) go in the flattened (m, width)
    # Jacobian, worked out once: the iterated update evaluates the model about four times.
    row = np.arange(m) * width
    at = np.concatenate([row + 2 * lu, row + 2 * lu + 1, row + 2 * lv, row + 2 * lv + 1])

    def model(xc: FloatArray) -> tuple[FloatArray, FloatArray]:
        pos = xc.reshape(-1, 2)
        ev = rss_links(pos[lu], pos[lv], a, c)
        g = ev.d_tx.T  # (2, m): d/dx, d/dy at the transmitter; the receiver's are negated
        H = np.zeros(m * width)
        H[at] = np.concatenate([g.reshape(-1), -g.reshape(-1)])
        return ev.predicted, H.reshape(m, width)

    return model


def _spd_inverse(A: FloatArray) -> FloatArray:
    """Inverse of the (symmetric positive definite) information; pseudo-inverse if singular.

    numpy's LU inverse: scipy's LAPACK potri pays its BLAS threads' start-up on small matrices and
    is slower than numpy's inverse on large ones whenever the machine is loaded (docs/benchmarks.md). Returned F-ordered (the
    transpose of the symmetric C-ordered inverse, no copy) for ``LowRankCovariance``, which reads
    its lower triangle only: no symmetrizing pass is needed.
    """
    try:
        inv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(A)
        inv = 0.5 * (inv + inv.T)
    return np.asarray(inv.T, dtype=np.float64)
