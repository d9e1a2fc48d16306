"""Batch maximum likelihood: the paper's eq. 4-10, generalized (docs/estimation.md).

Default ("ml"): positions (and per-node transmit / receive offsets) fitted to the RSSI itself,
residual ``s_l - (c_l + t_i + r_j + a_l log10 d_ij)`` whitened by each link's standard deviation,
a Huber loss on the whitened residual, Levenberg-Marquardt steps on the sparse normal equations.
Options: "ranges" (distances from RSSI, std proportional to distance) and "gauss-newton" (the
paper as written: ranges with equal weights R = sigma² I, undamped eq. 10 steps).

The solver minimizes ``sum rho(e_l) + priors`` where ``e_l`` are whitened residuals and the priors
(anchors, offsets, the offset gauge) are Gaussian rows appended to the system.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from snapd.estimator.batch.normal_equations import LinearSolver, NormalAssembler, PatternGrew, UpperMatrix
from snapd.estimator.excess import ExcessLoss, link_cost, link_psi, link_weights
from snapd.estimator.limits import DENSE_LIMIT
from snapd.estimator.model import (
    CHANNEL_SHARED,
    LN10,
    MIN_DISTANCE_M,
    Channel,
    FloatArray,
    IntArray,
    Links,
    distances,
    link_model,
    state_jacobian,
)
from snapd.estimator.offsets import OFFSET_HUBER_K, OFFSET_SIGMA_DB
from snapd.estimator.robust import HUBER_K, huber_cost, huber_weights

Domain = Literal["rss", "range"]
FIXED_OFFSET_SIGMA_DB = 1e-6


@dataclass(frozen=True, slots=True)
class Problem:
    """One batch problem.

    Attributes
    ----------
    links, channel : the aggregated data and its eq. 1 parameters per link
    sigma : (m,) std of each link's mean RSSI, dB (static shadowing plus fast fading / k)
    domain : "rss" (maximum likelihood in dB) or "range" (distances, std ``range_sigma``)
    range_sigma : (m,) std of each link's range, m (domain "range" only)
    huber_k : Huber threshold on whitened residuals, None for plain least squares
    excess : the excess-loss mixture on the links' residuals (``snapd.estimator.excess``: walls
        that only take power), None for Huber's loss alone
    offsets : estimate per-node transmit and receive offsets (domain "rss" only)
    offset_sigma_db : std of the zero-mean prior on each offset
    offset_huber : robust (Huber) prior on offsets: a few strongly biased sensors, most unbiased
    offset_huber_k : its threshold in units of ``offset_sigma_db``
    offset_gauge : pin the sum of all offsets to zero (a common offset is a change of ``c``, i.e.
        of the network's scale). Off by default: the robust prior alone then fixes the common
        part near the offsets' robust centre, so one biased sensor does not rescale the network
        as it does under a hard sum-to-zero gauge
    offset_free : (2n,) which of ``[t_1..t_n, r_1..r_n]`` are estimated (the others are held at 0);
        None for all
    anchor_idx, anchor_xy, anchor_sigma_m : positions known a priori (priors in the solve)
    """

    links: Links
    channel: Channel
    sigma: FloatArray
    domain: Domain = "rss"
    range_sigma: FloatArray | None = None
    huber_k: float | None = HUBER_K
    excess: ExcessLoss | None = None
    offsets: bool = False
    offset_sigma_db: float = OFFSET_SIGMA_DB
    offset_huber: bool = True
    offset_huber_k: float = OFFSET_HUBER_K
    offset_gauge: bool = False
    offset_free: npt.NDArray[np.bool_] | None = None
    anchor_idx: IntArray | None = None
    anchor_xy: FloatArray | None = None
    anchor_sigma_m: float = 0.01

    @property
    def n_nodes(self) -> int:
        return self.links.n_nodes

    @property
    def n_state(self) -> int:
        return 4 * self.n_nodes if self.offsets else 2 * self.n_nodes


@dataclass(frozen=True, slots=True)
class BatchResult:
    """The solve's outcome: state, its cost and the information at the optimum."""

    positions: FloatArray
    tx_offset: FloatArray
    rx_offset: FloatArray
    cost: float
    iterations: int
    converged: bool
    residuals: FloatArray  # (m,) whitened link residuals at the optimum
    information: sp.csr_matrix  # (n_state, n_state) J' W J + priors at the optimum (no damping)


def range_measurements(links: Links, channel: Channel) -> FloatArray:
    """Eq. 1 inverted per link: ``d = 10 ** ((s - c) / a)``."""
    return np.asarray(10.0 ** ((links.mean - channel.c) / channel.a), dtype=np.float64)


def _split(p: Problem, v: FloatArray) -> tuple[FloatArray, FloatArray | None, FloatArray | None]:
    n = p.n_nodes
    pos = v[: 2 * n].reshape(n, 2)
    if p.offsets:
        return pos, v[2 * n : 3 * n], v[3 * n :]
    return pos, None, None


def _range_jacobian(pos: FloatArray, links: Links, n_state: int) -> sp.csr_matrix:
    diff = pos[links.tx] - pos[links.rx]
    d = np.maximum(np.hypot(diff[:, 0], diff[:, 1]), MIN_DISTANCE_M)
    u = diff / d[:, None]
    m = links.size
    rows = np.repeat(np.arange(m), 4)
    ti, rj = links.tx, links.rx
    cols = np.stack([2 * ti, 2 * ti + 1, 2 * rj, 2 * rj + 1], axis=1).reshape(-1)
    vals = np.stack([u[:, 0], u[:, 1], -u[:, 0], -u[:, 1]], axis=1).reshape(-1)
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, n_state))


def whitened_position_jacobian(d_tx: FloatArray, links: Links, scale: FloatArray) -> sp.csr_matrix:
    """``diag(scale) @ state_jacobian(d_tx, links)`` (positions only), built directly.

    The same matrix entry for entry and in the layout scipy's product gives it: each row's
    non-zeros in descending column order, exact zeros dropped (a clipped link's row is empty).
    Every Levenberg-Marquardt evaluation builds it: 3.1 ms at N = 10,000 against 5.7 ms through
    the general sparse construction and product (docs/benchmarks.md, "Issue 12 item 8").
    """
    ti, rj = links.tx, links.rx
    m = links.size
    g0, g1 = d_tx[:, 0], d_tx[:, 1]
    ahead = ti < rj  # the transmitter's columns come first in ascending order
    first, second = np.where(ahead, rj, ti), np.where(ahead, ti, rj)
    cols = np.stack([2 * first + 1, 2 * first, 2 * second + 1, 2 * second], axis=1)
    vals = np.where(
        ahead[:, None], np.stack([-g1, -g0, g1, g0], axis=1), np.stack([g1, g0, -g1, -g0], axis=1)
    )
    data = (scale[:, None] * vals).reshape(-1)
    index = np.int32 if 2 * links.n_nodes < 2**31 else np.int64
    indices = cols.reshape(-1).astype(index)
    if np.count_nonzero(data) == data.shape[0]:
        indptr = np.arange(0, 4 * m + 1, 4, dtype=index)
    else:
        keep = data != 0.0
        indptr = np.zeros(m + 1, dtype=index)
        np.cumsum(keep.reshape(m, 4).sum(axis=1), out=indptr[1:])
        data, indices = data[keep], indices[keep]
    return sp.csr_matrix((data, indices, indptr), shape=(m, 2 * links.n_nodes))


def link_residuals(p: Problem, v: FloatArray) -> tuple[FloatArray, sp.csr_matrix]:
    """Whitened residuals ``e = (z - h(v)) / sigma`` and the whitened Jacobian of ``h``, (m, n_state)."""
    e, jacobian = _link_terms(p, v)
    return e, jacobian()


def _link_terms(p: Problem, v: FloatArray) -> tuple[FloatArray, Callable[[], sp.csr_matrix]]:
    """``link_residuals`` with the Jacobian left to build when asked for: a rejected
    Levenberg-Marquardt step needs only the residuals' cost (N = 10,000: 25 of 62 evaluations)."""
    pos, t, r = _split(p, v)
    if p.domain == "rss":
        ev = link_model(pos, p.links, p.channel, t, r)
        e = ev.residual(p.links.mean) / p.sigma
        if not p.offsets:
            return e, lambda: whitened_position_jacobian(ev.d_tx, p.links, 1.0 / p.sigma)
        return e, lambda: sp.csr_matrix(
            sp.diags(1.0 / p.sigma) @ state_jacobian(ev.d_tx, p.links, with_offsets=True)
        )
    assert p.range_sigma is not None
    z = range_measurements(p.links, p.channel)
    e = (z - np.maximum(distances(pos, p.links.tx, p.links.rx), MIN_DISTANCE_M)) / p.range_sigma
    range_sigma = p.range_sigma
    return e, lambda: sp.csr_matrix(sp.diags(1.0 / range_sigma) @ _range_jacobian(pos, p.links, p.n_state))


def prior_rows(p: Problem, v: FloatArray) -> tuple[FloatArray, sp.csr_matrix, FloatArray]:
    """Prior residuals, their Jacobian and a robust flag per row (1 = Huber applies, 0 = Gaussian)."""
    n = p.n_nodes
    res: list[FloatArray] = []
    rows: list[sp.csr_matrix] = []
    robust: list[FloatArray] = []
    if p.anchor_idx is not None and p.anchor_xy is not None and p.anchor_idx.shape[0]:
        k = p.anchor_idx.shape[0]
        cols = np.stack([2 * p.anchor_idx, 2 * p.anchor_idx + 1], axis=1).reshape(-1)
        e = (p.anchor_xy.reshape(-1) - v[cols]) / p.anchor_sigma_m
        J = sp.csr_matrix(
            (np.full(2 * k, 1.0 / p.anchor_sigma_m), (np.arange(2 * k), cols)), shape=(2 * k, p.n_state)
        )
        res.append(e)
        rows.append(J)
        robust.append(np.zeros(2 * k))
    if p.offsets:
        cols = np.arange(2 * n, 4 * n)
        free = p.offset_free if p.offset_free is not None else np.ones(2 * n, dtype=bool)
        # An offset that is not free is held at zero by a stiff Gaussian prior.
        scale = np.where(free, p.offset_sigma_db, FIXED_OFFSET_SIGMA_DB)
        e = -v[cols] / scale
        J = sp.csr_matrix((1.0 / scale, (np.arange(2 * n), cols)), shape=(2 * n, p.n_state))
        res.append(e)
        rows.append(J)
        robust.append(np.where(free & p.offset_huber, 1.0, 0.0))
        if not p.offset_gauge:
            return np.concatenate(res), sp.csr_matrix(sp.vstack(rows)), np.concatenate(robust)
        # Gauge: a common offset is the calibration's c (and so the network's scale): sum = 0.
        gauge_sigma = 1e-3 * math.sqrt(2 * n)
        res.append(np.array([-v[cols].sum() / gauge_sigma]))
        rows.append(
            sp.csr_matrix(
                (np.full(2 * n, 1.0 / gauge_sigma), (np.zeros(2 * n, dtype=np.intp), cols)),
                shape=(1, p.n_state),
            )
        )
        robust.append(np.zeros(1))
    if not res:
        return np.zeros(0), sp.csr_matrix((0, p.n_state)), np.zeros(0)
    return np.concatenate(res), sp.csr_matrix(sp.vstack(rows)), np.concatenate(robust)


def total_cost(p: Problem, v: FloatArray) -> float:
    """The objective: robust link cost plus prior cost."""
    e, _ = _link_terms(p, v)
    pe, _, robust = prior_rows(p, v)
    prior = huber_cost(pe[robust > 0], p.offset_huber_k) + huber_cost(pe[robust == 0], None)
    return link_cost(e, p.huber_k, p.excess) + prior


def _curvature_blocks(
    p: Problem, v: FloatArray, dcost: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Second-order term of the cost's Hessian per link: the 2x2 block ``[[c11, c12], [c12, c22]]``
    of ``-rho'(e_l) / sigma_l * hess h_l`` on ``p_i - p_j``.

    Gauss-Newton drops it; on RSS data it is not small (large residuals, a strongly curved
    log-distance model at short range) and without it the iterations creep linearly.
    ``hess h`` on ``q = p_i - p_j``: ``a/ln10 (I/d² - 2 q q'/d⁴)`` (RSS) or ``(I - q q'/d²)/d`` (range).
    """
    pos = v[: 2 * p.n_nodes].reshape(p.n_nodes, 2)
    links = p.links
    q = pos[links.tx] - pos[links.rx]
    d2 = np.maximum((q * q).sum(axis=1), MIN_DISTANCE_M**2)
    if p.domain == "rss":
        alpha = p.channel.a / LN10
        H11 = alpha * (1.0 / d2 - 2.0 * q[:, 0] ** 2 / d2**2)
        H22 = alpha * (1.0 / d2 - 2.0 * q[:, 1] ** 2 / d2**2)
        H12 = alpha * (-2.0 * q[:, 0] * q[:, 1] / d2**2)
        sigma = p.sigma
    else:
        assert p.range_sigma is not None
        d = np.sqrt(d2)
        H11 = (1.0 - q[:, 0] ** 2 / d2) / d
        H22 = (1.0 - q[:, 1] ** 2 / d2) / d
        H12 = -q[:, 0] * q[:, 1] / d2 / d
        sigma = p.range_sigma
    scale = -dcost / sigma
    return H11 * scale, H12 * scale, H22 * scale


def positive_part(
    c11: FloatArray, c12: FloatArray, c22: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each symmetric 2x2 block ``[[c11, c12], [c12, c22]]`` with its negative eigenvalues set to 0.

    A link's curvature block is indefinite: on RSS data ``hess h`` has the eigenvalues
    ``+-a/(ln10 d²)`` (across and along the link), so the exact Newton matrix of a large network
    is indefinite too (N = 10,000: 818 negative pivots of 20,000 at damping 1e-2), and its steps
    overshoot and are rejected. Keeping only each block's positive part makes the Newton matrix
    positive semi-definite (the Gauss-Newton part is) and keeps the curvature across each link,
    which the Gauss-Newton matrix lacks (``levenberg_marquardt`` uses it once an exact Newton
    step failed).
    """
    half_trace = 0.5 * (c11 + c22)
    radius = np.hypot(0.5 * (c11 - c22), c12)
    big, small = half_trace + radius, half_trace - radius  # eigenvalues, big >= small
    # Where small < 0 < big: big times the projector on big's eigenvector, (C - small I) / (big - small).
    mixed = (small < 0.0) & (big > 0.0)
    gap = np.where(mixed, big - small, 1.0)
    f = np.where(mixed, big / gap, 0.0)
    p11 = np.where(mixed, f * (c11 - small), c11)
    p12 = np.where(mixed, f * c12, c12)
    p22 = np.where(mixed, f * (c22 - small), c22)
    negative = big <= 0.0
    zero = np.zeros_like(c11)
    return (
        np.where(negative, zero, p11),
        np.where(negative, zero, p12),
        np.where(negative, zero, p22),
    )


def _curvature(p: Problem, v: FloatArray, dcost: FloatArray) -> sp.csr_matrix:
    """``_curvature_blocks`` as a sparse (n_state, n_state) matrix."""
    c11, c12, c22 = _curvature_blocks(p, v, dcost)
    blocks = np.stack([c11, c12, c12, c22], axis=1)  # (m, 4) row-major 2x2
    i, j = p.links.tx, p.links.rx
    rows_l, cols_l, vals_l = [], [], []
    for a_node, b_node, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        for r_ax in (0, 1):
            for c_ax in (0, 1):
                rows_l.append(2 * a_node + r_ax)
                cols_l.append(2 * b_node + c_ax)
                vals_l.append(sign * blocks[:, 2 * r_ax + c_ax])
    rows = np.concatenate(rows_l)
    cols = np.concatenate(cols_l)
    vals = np.concatenate(vals_l)
    return sp.csr_matrix((vals, (rows, cols)), shape=(p.n_state, p.n_state))


class _Evaluation:
    """Residuals, Jacobians and cost at one state (the normal equations are built only on demand,
    the links' Jacobian at its first use)."""

    __slots__ = ("PJ", "_J", "_jacobian", "cost", "e", "pe", "robust")

    def __init__(
        self,
        e: FloatArray,
        jacobian: Callable[[], sp.csr_matrix],
        pe: FloatArray,
        PJ: sp.csr_matrix,
        robust: FloatArray,
        cost: float,
    ) -> None:
        self.e, self.pe, self.PJ, self.robust, self.cost = e, pe, PJ, robust, cost
        self._jacobian = jacobian
        self._J: sp.csr_matrix | None = None

    @property
    def J(self) -> sp.csr_matrix:
        if self._J is None:
            self._J = self._jacobian()
        return self._J


def _evaluate(p: Problem, v: FloatArray) -> _Evaluation:
    e, jacobian = _link_terms(p, v)
    pe, PJ, robust = prior_rows(p, v)
    cost = (
        link_cost(e, p.huber_k, p.excess)
        + huber_cost(pe[robust > 0], p.offset_huber_k)
        + huber_cost(pe[robust == 0], None)
    )
    return _Evaluation(e, jacobian, pe, PJ, robust, cost)


def _irls(p: Problem, ev: _Evaluation) -> tuple[FloatArray, FloatArray, FloatArray]:
    """IRLS weights of the links and of the prior rows, and the gradient side ``J' W e``."""
    w = link_weights(ev.e, p.huber_k, p.excess)
    pw = np.where(ev.robust > 0, huber_weights(ev.pe, p.offset_huber_k), 1.0)
    g = ev.J.T @ link_psi(ev.e, p.huber_k, p.excess) + ev.PJ.T @ (pw * ev.pe)
    return w, pw, np.asarray(g, dtype=np.float64)


def _assemble(p: Problem, ev: _Evaluation) -> tuple[sp.csr_matrix, FloatArray]:
    """The IRLS (Gauss-Newton) normal matrix ``J' W J`` (priors included) and the gradient side."""
    w, pw, g = _irls(p, ev)
    A = sp.csr_matrix(ev.J.T @ sp.diags(w) @ ev.J + ev.PJ.T @ sp.diags(pw) @ ev.PJ)
    return A, g


def weighted_information(p: Problem, v: FloatArray) -> sp.csr_matrix:
    """The loss-weighted Gauss-Newton information at the state ``v``: the IRLS normal matrix
    ``J' W J`` with the priors' rows (no damping)."""
    return _assemble(p, _evaluate(p, v))[0]


def _normal(
    p: Problem, v: FloatArray, *, second_order: bool = False
) -> tuple[sp.csr_matrix, FloatArray, FloatArray, float]:
    ev = _evaluate(p, v)
    A, g = _assemble(p, ev)
    if second_order:
        A = sp.csr_matrix(A + _curvature(p, v, link_psi(ev.e, p.huber_k, p.excess)))
    return A, g, ev.e, ev.cost


def initial_state(p: Problem, positions: FloatArray) -> FloatArray:
    """State vector from positions (offsets zero)."""
    v = np.zeros(p.n_state)
    v[: 2 * p.n_nodes] = positions.reshape(-1)
    return v


def result_state(p: Problem, result: BatchResult, positions: FloatArray | None = None) -> FloatArray:
    """State vector of a solve's result (a warm start): its offsets when the problem has them,
    with its own positions or the ``positions`` given."""
    parts = [(result.positions if positions is None else positions).reshape(-1)]
    if p.offsets:
        parts += [result.tx_offset, result.rx_offset]
    return np.concatenate(parts)


class _Steps:
    """The damped normal equations of one problem in a fixed pattern, and their solve."""

    def __init__(self, p: Problem, ev: _Evaluation) -> None:
        self._p = p
        self._solver = LinearSolver()
        self._assembler = NormalAssembler(p.n_state, ev.J, ev.PJ, p.links.tx, p.links.rx)

    @property
    def pattern(self) -> UpperMatrix:
        return self._assembler.pattern

    def gauss_newton(self, ev: _Evaluation) -> tuple[FloatArray, FloatArray]:
        """Data of the IRLS normal matrix ``J' W J`` (priors included) and the gradient side."""
        p = self._p
        w, pw, g = _irls(p, ev)
        try:
            data = self._assembler.gauss_newton(ev.J, w, ev.PJ, pw)
        except PatternGrew:
            self._assembler = NormalAssembler(p.n_state, ev.J, ev.PJ, p.links.tx, p.links.rx)
            data = self._assembler.gauss_newton(ev.J, w, ev.PJ, pw)
        return data, g

    def curvature(self, v: FloatArray, ev: _Evaluation, *, positive: bool = False) -> FloatArray:
        """The curvature term in the pattern; with ``positive`` its positive part (``positive_part``)."""
        p = self._p
        blocks = _curvature_blocks(p, v, link_psi(ev.e, p.huber_k, p.excess))
        return self._assembler.curvature(*(positive_part(*blocks) if positive else blocks))

    def solve(self, data: FloatArray, g: FloatArray) -> FloatArray:
        pattern = self.pattern
        if pattern.n <= DENSE_LIMIT:
            U = pattern.csc(data).toarray()
            M = U + U.T - np.diag(np.diag(U))
            return np.asarray(np.linalg.solve(M, g), dtype=np.float64)
        return self._solver.solve(pattern, data, g)


def levenberg_marquardt(
    p: Problem,
    positions: FloatArray,
    *,
    max_iterations: int = 100,
    tol: float = 1e-5,
    state: FloatArray | None = None,
) -> BatchResult:
    """Robust Levenberg-Marquardt (IRLS Huber weights re-evaluated every step).

    Gauss-Newton normal equations far from the optimum; once steps only lower the cost by less
    than 1e-3 relative, the second-order term of the Hessian is added (``_curvature_blocks``),
    which turns the linear creep of Gauss-Newton on these large-residual problems into Newton
    convergence. The first Newton step that does not descend (the exact term is indefinite) is
    tried again at once with each link's curvature block cut to its positive part
    (``positive_part``), and every later Newton step of the solve uses that part: a solve whose
    exact Newton steps all descend is the same as before, and a large network's iterations stop
    alternating rejected Newton steps with Gauss-Newton ones (N = 10,000: 56 factorizations
    instead of 94, docs/benchmarks.md "Issue 12 item 8"). A positive-part Newton step that does
    not descend falls back to Gauss-Newton. Damping ``lambda * diag`` (of the Gauss-Newton
    matrix) with Nielsen's update; it also regularizes the
    anchor-free gauge. The returned information matrix has no damping. Stops when a step lowers
    the cost by less than ``tol * cost`` (plus 1e-12). A rejected step costs one cost evaluation,
    not the normal equations; the matrices live in one fixed pattern (``normal_equations``).
    """
    v = initial_state(p, positions) if state is None else state.copy()
    ev = _evaluate(p, v)
    steps = _Steps(p, ev)
    A, g = steps.gauss_newton(ev)
    cost = ev.cost
    lam = 1e-4
    nu = 2.0
    newton = False
    positive = False  # Newton steps take the curvature's positive part (after an exact one failed)
    converged = False
    it = 0
    while it < max_iterations:
        it += 1
        diag_at = steps.pattern.diagonal_at
        diag = A[diag_at]
        H = A + steps.curvature(v, ev, positive=positive) if newton else A
        damped = H.copy()
        damped[diag_at] += lam * (diag + 1e-9 * max(float(diag.mean()), 1e-12))
        try:
            step = steps.solve(damped, g)
            ok = bool(np.all(np.isfinite(step)))
        except (np.linalg.LinAlgError, RuntimeError):
            ok = False
        predicted = float(step @ g - 0.5 * step @ steps.pattern.matvec(H, step)) if ok else -1.0
        if not ok or predicted <= 0.0:
            if newton and not positive:
                positive = True
                continue
            if newton:
                newton = False
                continue
            lam *= nu
            nu *= 2.0
            continue
        v_new = v + step
        ev_new = _evaluate(p, v_new)
        actual = cost - ev_new.cost
        if actual >= 0.0:
            rho = actual / predicted
            v, ev, cost = v_new, ev_new, ev_new.cost
            A, g = steps.gauss_newton(ev)
            lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
            nu = 2.0
            # Converged when a step gains less than tol of the cost (GTSAM's default relative
            # tolerance is 1e-5 too); the absolute 1e-12 lets noise-free problems reach ~0 exactly.
            if actual <= tol * cost + 1e-12 or float(np.abs(step).max()) < 1e-10:
                converged = True
                break
            if actual < 1e-3 * cost:
                newton = True
        elif newton and not positive:
            positive = True
        elif newton:
            newton = False
        else:
            lam *= nu
            nu *= 2.0
            if lam > 1e12:
                converged = True  # no descent direction left: a (possibly flat) minimum
                break
    return _result(p, v, cost, it, converged)


def lowest_cost(
    p: Problem, first: BatchResult, starts: Iterable[FloatArray], *, max_iterations: int
) -> BatchResult:
    """``first`` or the solve of ``p`` from one of ``starts``, whichever has the lowest finite cost
    (the earlier on a tie)."""
    best = first
    for x0 in starts:
        other = levenberg_marquardt(p, x0, max_iterations=max_iterations)
        if math.isfinite(other.cost) and other.cost < best.cost:
            best = other
    return best


def gauss_newton(p: Problem, positions: FloatArray, *, iterations: int = 20) -> BatchResult:
    """The paper's eq. 10 as written: ``ds = (H' R^-1 H)^+ H' R^-1 dz``, no damping, no robust loss.

    The pseudo-inverse takes the minimum-norm step in the anchor-free gauge. Dense: for the
    paper's small networks.
    """
    v = initial_state(p, positions)
    cost = total_cost(p, v)
    it = 0
    while it < iterations:
        it += 1
        e, J = link_residuals(p, v)
        pe, PJ, _ = prior_rows(p, v)
        M = sp.vstack([J, PJ]).toarray()
        step, *_ = np.linalg.lstsq(M, np.concatenate([e, pe]), rcond=None)
        v = v + step
        new = total_cost(p, v)
        if abs(cost - new) <= 1e-12 * max(cost, 1.0):
            cost = new
            break
        cost = new
    return _result(p, v, cost, it, bool(np.isfinite(cost)))


def result_at(p: Problem, v: FloatArray, *, iterations: int, converged: bool) -> BatchResult:
    """The outcome at the state ``v`` (not necessarily an optimum): its cost, residuals and
    information, as a solve ending there reports them."""
    return _result(p, v, total_cost(p, v), iterations, converged)


def _result(p: Problem, v: FloatArray, cost: float, iterations: int, converged: bool) -> BatchResult:
    e, J = link_residuals(p, v)
    _, PJ, _ = prior_rows(p, v)
    info = sp.csr_matrix(J.T @ J + PJ.T @ PJ)
    pos, t, r = _split(p, v)
    n = p.n_nodes
    return BatchResult(
        positions=np.array(pos, dtype=np.float64),
        tx_offset=np.array(t) if t is not None else np.zeros(n),
        rx_offset=np.array(r) if r is not None else np.zeros(n),
        cost=cost,
        iterations=iterations,
        converged=converged,
        residuals=e,
        information=info,
    )


def rss_sigma(
    links: Links,
    sigma_static_db: float,
    *,
    separate_pairs: bool = False,
    static_scale: FloatArray | None = None,
) -> FloatArray:
    """Honest std of each link's mean RSSI: ``sqrt(sigma_static² + sigma_fast² / k)``.

    Static shadowing does not average out over repeated samples of one link; only the fast part
    (pooled within-link variance) shrinks with the count k. With ``separate_pairs``, a pair
    measured in both directions shares its static shadowing, so each direction carries it twice
    (the two together then inform like one link, not two independent ones). ``static_scale``
    (m,) multiplies each link's static std (heteroscedastic shadowing, ``shadowing.static_scale``).

    A link measured on K radio channels averages the frequency-selective part of its shadowing
    over them: its static variance is sigma² (shared + (1 - shared) / K), ``shared`` the part
    common to all channels (``model.CHANNEL_SHARED``, measured at 2.4 GHz). So the weights, the
    covariances and the Cramér-Rao bound follow the number of channels of each link.
    """
    fast = links.pooled_fast_variance()
    k = links.channel_count().astype(np.float64)
    static = sigma_static_db**2 * np.where(k > 1, CHANNEL_SHARED + (1.0 - CHANNEL_SHARED) / k, 1.0)
    if static_scale is not None:
        static = static * static_scale**2
    if separate_pairs:
        n = links.n_nodes
        key = np.minimum(links.tx, links.rx).astype(np.int64) * n + np.maximum(links.tx, links.rx)
        _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
        static = static * counts[inv]
    return np.asarray(np.sqrt(static + fast / links.count), dtype=np.float64)


def range_sigma(links: Links, channel: Channel, sigma_db: FloatArray, *, proportional: bool) -> FloatArray:
    """Std of each link's range from RSSI: ``d sigma_dB ln10 / (10 n_p)`` (proportional) or constant.

    The constant form is the paper's ``R = sigma² I``: one std for every link, the mean of the
    proportional ones (it only scales the covariance; the estimate does not depend on it).
    """
    d = range_measurements(links, channel)
    prop = d * sigma_db * LN10 / np.abs(channel.a)
    if proportional:
        return np.asarray(prop, dtype=np.float64)
    return np.full(links.size, float(prop.mean()))
