"""Recursive least squares, the paper's eq. 11-14, as pure functions (filterpy-style).

Shapes: ``x`` (n,), ``P`` (n, n), ``z`` (m,), ``R`` (m, m), ``H`` (m, n). The paper writes the state
as ``s``; here it is ``x``. ``update`` is one step of eq. 11-14 for a measurement model linearized
as ``h(x) + H dx``; ``iterated_update`` relinearizes within the step (iterated EKF, Bell and
Cathey 1993), which is what a range or RSS model needs far from the truth. ``update_columns`` is
the same step for an ``H`` with few non-zero columns (a report touches four sensors), without
forming ``H``: O(n k) for the gain instead of O(n^2 m). ``LowRankCovariance`` keeps eq. 14's
down-dates as a product ``U V'`` and applies them in blocks, so the O(n^2) part of every update runs
at matrix-multiply speed instead of at memory speed.

The stateful ``RecursiveEstimator`` (the daemon's, fed after every RSSI_REPORT) is in
``snapd.estimator.streaming``; it calls these functions.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.linalg as sla

from snapd.estimator.model import FloatArray, IntArray


def gain(PHt: FloatArray, S: FloatArray) -> FloatArray:
    """Eq. 12, ``K = P H' S^-1``, from ``P H'`` (n, m) and ``S`` (m, m) symmetric positive definite.

    ``S`` is small (one report: m <= 6) and well conditioned (it contains R), so it is inverted
    once and applied from the right: a solve with the (m, n) right-hand side ``(P H')'`` costs far
    more for the same numbers (and scipy's Cholesky of a 3 x 3 matrix costs 50x numpy's inverse).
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
    # (12) K = P H' S^-1   (solved, not inverted: S is symmetric positive definite)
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
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The iterated-EKF loop on the columns the measurement touches: returns (w, H, S).

    Every iterate is kept as ``x_i = x + P[:, cols] w`` (the gain's column space), so the MAP cost
    ``(x_i - x)' P^-1 (x_i - x) = w' P[cols, cols] w`` plus the measurement term is cheap to
    evaluate; with more than one iteration each step is halved until that cost does not rise
    (a damped iterated EKF: plain Gauss-Newton oscillates on a range far from the prior).
    """
    Rinv = np.linalg.inv(R)

    def cost(wv: FloatArray) -> float:
        h, _ = model(x0c + Pcc @ wv)
        r = z - h
        return float(wv @ Pcc @ wv + r @ Rinv @ r)

    w = np.zeros(x0c.shape[0])
    xi = x0c
    hx, H = model(xi)
    current = cost(w) if iterations > 1 else 0.0
    S = H @ Pcc @ H.T + R
    for it in range(max(iterations, 1)):
        # (13) S = H P H' + R at the current linearization point
        S = H @ Pcc @ H.T + R
        # (11)-(12) K (z - h(x_i) - H (x - x_i)), with K = P H' S^-1 written as P H' u
        u = np.linalg.solve(S, z - hx - H @ (x0c - xi))
        w_next = H.T @ u
        if iterations > 1:
            t = 1.0
            while t > 1e-3 and cost(w + t * (w_next - w)) > current:
                t *= 0.5
            w_next = w + t * (w_next - w)
            current = cost(w_next)
        step = float(np.max(np.abs(Pcc @ (w_next - w)))) if w.size else 0.0
        w = w_next
        xi = x0c + Pcc @ w
        if step < tol or it == iterations - 1:
            break
        hx, H = model(xi)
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
    iteration is exactly ``update``. The covariance is eq. 14 with the last gain and Jacobian.
    """
    w, H, S = _iterate(P, x, z, R, model, iterations, tol)
    PHt = P @ H.T
    # (12) K = P H' S^-1
    K = gain(PHt, S)
    # (14) P = (I - K H) P = P - K (P H')'
    P_new = P - K @ PHt.T
    return x + P @ w, 0.5 * (P_new + P_new.T)


class LowRankCovariance:
    """``P = base - U V'`` with the down-dates of eq. 14 kept as thin factors until ``max_rank``.

    ``columns(idx)`` gives ``P[:, idx]`` in O(n (k + r)); ``downdate(K, PHt)`` records
    ``P -= K PHt'`` (eq. 14 written with ``H P = (P H')'``) in O(n m); the factors are folded into
    ``base`` with one matrix product every ``max_rank`` columns. ``dense()`` is the full matrix.
    """

    def __init__(self, base: FloatArray, *, max_rank: int = 48) -> None:
        self.max_rank = max_rank
        self.base: FloatArray = np.zeros((0, 0))
        self._U: FloatArray = np.zeros((0, 0))
        self._V: FloatArray = np.zeros((0, 0))
        self._rank = 0
        self._folds = 0
        self.replace(base)

    @property
    def size(self) -> int:
        return int(self.base.shape[0])

    def columns(self, idx: IntArray) -> FloatArray:
        cols = self.base[:, idx]
        if self._rank:
            r = self._rank
            cols = cols - self._U[:, :r] @ self._V[idx, :r].T
        return np.asarray(cols, dtype=np.float64)

    def block(self, idx: IntArray) -> FloatArray:
        """``P[idx][:, idx]``."""
        return self.columns(idx)[idx]

    def node_blocks(self) -> FloatArray:
        """The (n/2, 2, 2) diagonal blocks of ``P`` (per-sensor covariances) in O(n r), no fold."""
        k = np.arange(self.size // 2)
        b = np.empty((k.shape[0], 2, 2))
        for i in (0, 1):
            for j in (0, 1):
                b[:, i, j] = self.base[2 * k + i, 2 * k + j]
        if self._rank:
            r = self._rank
            U = self._U[:, :r].reshape(-1, 2, r)
            V = self._V[:, :r].reshape(-1, 2, r)
            b -= np.einsum("nir,njr->nij", U, V)
        return np.asarray(0.5 * (b + b.transpose(0, 2, 1)), dtype=np.float64)

    def add_diagonal(self, idx: IntArray, values: FloatArray) -> None:
        """``P[idx, idx] += values`` (process noise)."""
        self.base[idx, idx] += values

    def downdate(self, K: FloatArray, PHt: FloatArray) -> None:
        m = K.shape[1]
        if self._rank + m > self.max_rank:
            self.flush()
        if m > self.max_rank:
            self.base -= K @ PHt.T
            return
        r = self._rank
        self._U[:, r : r + m] = K
        self._V[:, r : r + m] = PHt
        self._rank = r + m

    def flush(self) -> None:
        if not self._rank:
            return
        r = self._rank
        sla.blas.dgemm(
            -1.0, self._U[:, :r], self._V[:, :r], beta=1.0, c=self.base, trans_b=True, overwrite_c=True
        )
        self._rank = 0
        self._folds += 1
        if self._folds % 32 == 0:
            # K (P H')' is symmetric but for round-off; fold the asymmetry back now and then (an
            # O(n^2) pass that would cost more than the product if done on every fold).
            self._symmetrize()

    def _symmetrize(self) -> None:
        self.base += self.base.T
        self.base *= 0.5

    def dense(self) -> FloatArray:
        self.flush()
        return np.asarray(0.5 * (self.base + self.base.T), dtype=np.float64)

    def replace(self, base: FloatArray) -> None:
        """A new covariance (after a relinearization or a grown state), factors dropped."""
        self.base = np.array(base, dtype=np.float64, order="F")
        n = self.base.shape[0]
        self._U = np.zeros((n, self.max_rank), order="F")
        self._V = np.zeros((n, self.max_rank), order="F")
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
) -> FloatArray:
    """``iterated_update`` for an ``H`` that is zero outside ``cols``; updates ``P`` in place.

    ``model(x_cols)`` takes the state restricted to ``cols`` and returns ``(h, H_cols)`` with
    ``H_cols`` of shape (m, len(cols)). Returns the new ``x``. With ``iterations=1`` this is
    exactly ``update`` (eq. 11-14) at the current state.
    """
    Pc = P.columns(cols)  # P[:, cols], (n, k)
    w, Hc, S = _iterate(Pc[cols], x[cols], z, R, model, iterations, tol)
    PHt = Pc @ Hc.T
    # (12) K = P H' S^-1
    K = gain(PHt, S)
    # (14) P = (I - K H) P = P - K (P H')'
    P.downdate(K, PHt)
    # (11) x = x + K (z - h(x)) at the last linearization, kept as x + P H' u
    return np.asarray(x + Pc @ w, dtype=np.float64)
