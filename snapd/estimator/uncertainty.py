"""Covariances, 95 % ellipses and the Cramér-Rao bound (docs/estimation.md).

Information matrices are over node-interleaved positions ``[x_1, y_1, x_2, ...]`` (offsets, when
estimated, are eliminated by the Schur complement first). A covariance is only meaningful in a
stated frame: in the paper's relative frame the three coordinates that define it (sensor 1's x, y
and sensor 2's y) are fixed, and the covariance is the inverse of the remaining information; the
error after best alignment belongs to the pseudo-inverse.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy import special

from snapd.estimator.calibration import Calibration
from snapd.estimator.model import LN10, MIN_DISTANCE_M, FloatArray, IntArray
from snapd.estimator.results import Ellipse, MirrorPlace, NodePosition
from snapd.estimator.selected_inverse import NotFactorizable, SelectedInverse

CHI2_2_95 = -2.0 * math.log(0.05)
# Up to this many position coordinates the covariances come from one dense inverse; above, from
# the sparse factorization by selected inversion (Takahashi's equations, ``selected_inverse``),
# which is faster beyond (docs/benchmarks.md).
DENSE_COV_LIMIT = 1000
# When selected inversion is not possible (a pivot off the diagonal), up to this many coordinates
# fall back to the dense inverse, above to solves with blocks of right-hand sides.
DENSE_FALLBACK_LIMIT = 4000
# In the paper's relative frame the reflection is fixed by the sign of sensor 3's y. When the
# estimate's sign is wrong with more than this probability, every node off the x axis is also
# reported at its mirror image, with that probability (``mirror_place``).
REFLECTION_P = 0.01


def schur_positions(info: sp.spmatrix, n_nodes: int) -> sp.csr_matrix:
    """Position information with the offsets eliminated: ``F_pp - F_po F_oo^-1 F_op``."""
    size = info.shape[0]
    F = sp.csr_matrix(info)
    if size == 2 * n_nodes:
        return F
    p = 2 * n_nodes
    Fpp = F[:p, :p]
    Fpo = F[:p, p:]
    Foo = sp.csc_matrix(F[p:, p:])
    # The offset block is small-bandwidth and well conditioned (priors on every offset).
    if Foo.shape[0] <= 2000:
        X = np.linalg.solve(Foo.toarray(), Fpo.T.toarray())
        return sp.csr_matrix(Fpp - Fpo @ X)
    X = spla.splu(Foo).solve(Fpo.T.toarray())
    return sp.csr_matrix(Fpp - Fpo @ X)


def node_covariances(info: sp.spmatrix, fixed: Sequence[int] = ()) -> FloatArray:
    """(n, 2, 2) per-node covariance: inverse of the position information with ``fixed`` coords removed.

    Fixed coordinates get zero variance. A singular remainder (a network that is not rigid) is
    regularized by a ridge of 1e-9 of the mean diagonal: the non-rigid directions then show up as
    huge variances rather than as an error.
    """
    size = info.shape[0]
    keep = np.setdiff1d(np.arange(size), np.asarray(fixed, dtype=np.intp))
    F = sp.csr_matrix(info)[keep][:, keep]
    ridge = 1e-9 * max(float(F.diagonal().mean()), 1e-12)
    Fr = sp.csc_matrix(F + ridge * sp.identity(keep.shape[0]))
    if size > DENSE_COV_LIMIT:
        try:
            return _selected_blocks(Fr, keep, size)
        except NotFactorizable:
            pass
    if size <= DENSE_FALLBACK_LIMIT:
        return _dense_blocks(Fr, keep, size)
    return _solved_blocks(Fr, keep, size)


def _dense_blocks(Fr: sp.csc_matrix, keep: IntArray, size: int) -> FloatArray:
    n = size // 2
    full = np.zeros((size, size))
    Fd = Fr.toarray()
    try:
        C = np.linalg.inv(Fd)
    except np.linalg.LinAlgError:
        C = np.linalg.pinv(Fd)
    full[np.ix_(keep, keep)] = C
    return np.stack([full[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(n)])


def _selected_blocks(Fr: sp.csc_matrix, keep: IntArray, size: int) -> FloatArray:
    """The 2x2 blocks by selected inversion; a coordinate pair outside the factor's pattern (no
    structural coupling of a node's x and y) is solved for directly."""
    return _selected_blocks_of(SelectedInverse(Fr), keep, size)


def _selected_blocks_of(inv: SelectedInverse, keep: IntArray, size: int) -> FloatArray:
    n = size // 2
    pos_in_keep = np.full(size, -1, dtype=np.intp)
    pos_in_keep[keep] = np.arange(keep.shape[0])
    kx, ky = pos_in_keep[0::2], pos_in_keep[1::2]
    out = np.zeros((n, 2, 2))
    has_x, has_y = kx >= 0, ky >= 0
    out[has_x, 0, 0] = inv.entries(kx[has_x], kx[has_x])[0]
    out[has_y, 1, 1] = inv.entries(ky[has_y], ky[has_y])[0]
    both = np.flatnonzero(has_x & has_y)
    xy, found = inv.entries(kx[both], ky[both])
    out[both, 0, 1] = out[both, 1, 0] = xy
    for node in both[~found]:
        unit = np.zeros(keep.shape[0])
        unit[ky[node]] = 1.0
        out[node, 0, 1] = out[node, 1, 0] = inv.solve(unit)[kx[node]]
    return out


def _solved_blocks(Fr: sp.csc_matrix, keep: IntArray, size: int) -> FloatArray:
    n = size // 2
    out = np.zeros((n, 2, 2))
    lu = spla.splu(Fr, permc_spec="COLAMD")
    pos_in_keep = np.full(size, -1, dtype=np.intp)
    pos_in_keep[keep] = np.arange(keep.shape[0])
    block = 512
    cols = np.arange(keep.shape[0])
    for start in range(0, cols.shape[0], block):
        c = cols[start : start + block]
        rhs = np.zeros((keep.shape[0], c.shape[0]))
        rhs[c, np.arange(c.shape[0])] = 1.0
        sol = lu.solve(rhs)
        for col_pos, kc in enumerate(c):
            coord = int(keep[kc])
            node, axis = divmod(coord, 2)
            for other in (2 * node, 2 * node + 1):
                ko = pos_in_keep[other]
                if ko >= 0:
                    out[node, axis, other - 2 * node] = sol[ko, col_pos]
    return out


def pinv_node_covariances(info: sp.spmatrix) -> FloatArray:
    """(n, 2, 2) blocks of the pseudo-inverse: the covariance after best rigid alignment (dense)."""
    F = sp.csr_matrix(info).toarray()
    n = F.shape[0] // 2
    C = np.linalg.pinv(F, rcond=1e-10, hermitian=True)
    return np.stack([C[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] for k in range(n)])


def ellipse(cov: FloatArray, chi2: float = CHI2_2_95) -> tuple[float, float, float]:
    """Semi-axes (major, minor) in metres and the major axis's angle in degrees of a 2x2 covariance."""
    major, minor, angle = ellipses(cov, chi2)
    return float(major[0]), float(minor[0]), float(angle[0])


def ellipses(covs: FloatArray, chi2: float = CHI2_2_95) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``ellipse`` of every covariance of a (n, 2, 2) stack at once: (major, minor, angle) arrays.

    One stacked ``eigh`` (the same LAPACK routine per matrix, so the same numbers as ``ellipse``)
    instead of one call per node: 10,000 nodes 0.86 -> 0.05 s of the report (profiled).
    """
    stack = np.asarray(covs, dtype=np.float64).reshape(-1, 2, 2)
    w, V = np.linalg.eigh(0.5 * (stack + np.swapaxes(stack, 1, 2)))
    w = np.maximum(w, 0.0)
    major = V[:, :, 1]
    return np.sqrt(chi2 * w[:, 1]), np.sqrt(chi2 * w[:, 0]), np.degrees(np.arctan2(major[:, 1], major[:, 0]))


def inside_ellipse(error: FloatArray, cov: FloatArray, chi2: float = CHI2_2_95) -> bool:
    """Whether an error vector lies inside the covariance's ellipse (Mahalanobis² <= chi2)."""
    try:
        m2 = float(error @ np.linalg.solve(cov, error))
    except np.linalg.LinAlgError:
        return bool(np.allclose(error, 0.0))
    return m2 <= chi2


def reflection_probability(y3: float, var_y3: float) -> float:
    """Probability that the relative frame's reflection is wrong: sensor 3's y has the wrong sign.

    ``y3`` is the estimate's (>= 0 in the frame), ``var_y3`` its variance there; Gaussian tail
    ``Phi(-|y3| / std)``. A rigid network is then right up to a mirror image across the x axis.
    """
    if not (var_y3 > 0.0 and math.isfinite(var_y3)):
        return 0.0 if var_y3 == 0.0 and y3 != 0.0 else 0.5
    return 0.5 * math.erfc(abs(y3) / math.sqrt(2.0 * var_y3))


def mirror_place(
    x: float, y: float, cov: FloatArray, p: float, *, with_ellipse: bool = True
) -> MirrorPlace | None:
    """The node's second place when the frame's reflection is wrong with probability ``p``:
    ``(x, -y)`` with the covariance mirrored across the x axis. None on the axis (one place)."""
    if y == 0.0:
        return None
    mc = np.asarray(cov, dtype=np.float64) * np.array([[1.0, -1.0], [-1.0, 1.0]])
    return MirrorPlace(
        x=float(x),
        y=float(-y),
        cov=((float(mc[0, 0]), float(mc[0, 1])), (float(mc[1, 0]), float(mc[1, 1]))),
        p=float(p),
        ellipse=Ellipse(*ellipse(mc)) if with_ellipse else None,
    )


def covers(node: NodePosition, xy: FloatArray | Sequence[float], chi2: float = CHI2_2_95) -> bool:
    """Whether ``xy`` is inside the node's 95 % region: its ellipse, or its mirror place's."""
    point = np.asarray(xy, dtype=np.float64)
    if inside_ellipse(point - np.array([node.x, node.y]), np.array(node.cov), chi2):
        return True
    m = node.mirror
    return m is not None and inside_ellipse(point - np.array([m.x, m.y]), np.array(m.cov), chi2)


def fisher_information(
    positions: FloatArray, i: IntArray, j: IntArray, a: FloatArray | float, sigma_db: FloatArray | float
) -> sp.csr_matrix:
    """Fisher information of RSS links (log-normal shadowing): ``b / d⁴ u u'`` on p_i - p_j.

    ``b = (a / (sigma ln10))²`` with ``a = -10 n_p`` (Patwari et al. 2003). Positions only.
    """
    n = positions.shape[0]
    diff = positions[i] - positions[j]
    d2 = np.maximum((diff * diff).sum(axis=1), MIN_DISTANCE_M**2)
    g = diff * (np.asarray(a) / (np.asarray(sigma_db) * LN10) / d2)[:, None]
    m = diff.shape[0]
    rows = np.repeat(np.arange(m), 4)
    cols = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).reshape(-1)
    vals = np.stack([g[:, 0], g[:, 1], -g[:, 0], -g[:, 1]], axis=1).reshape(-1)
    J = sp.csr_matrix((vals, (rows, cols)), shape=(m, 2 * n))
    return sp.csr_matrix(J.T @ J)


def aligned_node_covariances(info: sp.spmatrix, positions: FloatArray) -> FloatArray:
    """(n, 2, 2) blocks of the pseudo-inverse from the sparse factor, for a rigid network.

    With any generalized inverse ``G`` of ``F`` (here: ``F`` with three coordinates fixed,
    inverted, padded with zeros) the pseudo-inverse is ``P G P``, ``P = I - N N'`` the projector
    off the null space ``N`` (x and y translation, rotation about the centroid of ``positions``).
    Its diagonal blocks need the blocks of ``G`` (selected inversion), ``G N`` (three solves) and
    ``N' G N``. Raises ``NotFactorizable`` when ``F`` is not rigid (a pivot near zero: more null
    directions than the three motions).
    """
    F = sp.csr_matrix(info)
    size = F.shape[0]
    n = size // 2
    c = positions - positions.mean(axis=0)
    first = 0
    second = int(np.argmax(np.abs(c[:, 0] - c[first, 0])))  # fixing its y pins the rotation
    fixed = [2 * first, 2 * first + 1, 2 * second + 1]
    keep = np.setdiff1d(np.arange(size), fixed)
    K = sp.csc_matrix(F[keep][:, keep])
    inv = SelectedInverse(K)  # no ridge: a rigid network's K is regular, and a ridge biases P G P
    if inv.smallest_pivot <= 1e-10 * max(float(K.diagonal().mean()), 1e-300):
        raise NotFactorizable("the network is not rigid")
    G = _selected_blocks_of(inv, keep, size)
    N = np.stack(
        [np.tile([1.0, 0.0], n), np.tile([0.0, 1.0], n), np.column_stack([-c[:, 1], c[:, 0]]).reshape(-1)],
        axis=1,
    )
    N, _ = np.linalg.qr(N)  # orthonormal basis of the trivial motions
    GN = np.zeros((size, 3))
    for k in range(3):
        GN[keep, k] = inv.solve(N[keep, k])
    M = N.T @ GN
    Nk = N.reshape(n, 2, 3)
    Qk = GN.reshape(n, 2, 3)
    cross = np.einsum("nia,nja->nij", Nk, Qk)
    return np.asarray(
        G - cross - cross.transpose(0, 2, 1) + np.einsum("nia,ab,njb->nij", Nk, M, Nk), dtype=np.float64
    )


def relative_bound(info: sp.spmatrix, positions: FloatArray | None = None) -> FloatArray:
    """Per-node relative Cramér-Rao bound (m): ``sqrt(trace(pinv(F)_ii))`` (anchor-free, aligned).

    With the ``positions`` the information was evaluated at, a large rigid network takes the sparse
    path (``aligned_node_covariances``, far cheaper than the dense pseudo-inverse); otherwise, and
    whenever that path declines, the dense pseudo-inverse.
    """
    C: FloatArray | None = None
    if positions is not None and info.shape[0] > DENSE_COV_LIMIT:
        try:
            C = aligned_node_covariances(info, positions)
        except NotFactorizable:
            C = None
    if C is None:
        C = pinv_node_covariances(info)
    return np.sqrt(np.maximum(C[:, 0, 0] + C[:, 1, 1], 0.0))


def predict_bound(
    layout: Mapping[int, tuple[float, float]],
    calibration: Calibration,
    *,
    max_range_m: float | None = None,
    anchors: Sequence[int] = (),
) -> dict[int, float]:
    """Per-sensor RMS bound (m) for a planned layout: what an efficient estimator can reach.

    Every pair within ``max_range_m`` (all pairs when None) is a link with the calibration's
    ``a`` and ``sigma_db``. Anchor-free it is the relative bound (after best rigid alignment);
    with three or more ``anchors`` (ids of the layout) it is the absolute bound of the others.
    """
    ids = sorted(layout)
    pos = np.array([layout[k] for k in ids], dtype=np.float64)
    n = len(ids)
    ii, jj = np.triu_indices(n, 1)
    if max_range_m is not None:
        keep = np.hypot(*(pos[ii] - pos[jj]).T) <= max_range_m
        ii, jj = ii[keep], jj[keep]
    F = fisher_information(pos, ii.astype(np.intp), jj.astype(np.intp), calibration.a, calibration.sigma_db)
    if len(anchors) >= 3:
        index = {k: n_ for n_, k in enumerate(ids)}
        fixed = [c for a in anchors for c in (2 * index[a], 2 * index[a] + 1)]
        C = node_covariances(F, fixed)
        bound = np.sqrt(C[:, 0, 0] + C[:, 1, 1])
    else:
        bound = relative_bound(F, pos)
    return {k: float(bound[n_]) for n_, k in enumerate(ids)}


def covariance_scale(residuals: FloatArray, huber_k: float | None, *, unknowns: int) -> float:
    """Factor on the model covariance so that it stays honest: never below 1.

    The Huber estimate's covariance is ``E[psi²] / E[psi']²`` times the least-squares one
    (Huber 1981), estimated from the whitened residuals with ``m / (m - p)`` for the unknowns
    fitted (the residuals of a fit are smaller than the noise). Plain least squares uses the
    a-posteriori variance factor ``sum e² / (m - p)``. Residuals heavier than the calibration's
    sigma raise the factor; lighter ones never lower it below the model's.
    """
    m = residuals.shape[0]
    dof = m - unknowns
    if dof <= 0:
        return 1.0
    if huber_k is None:
        factor = float((residuals**2).sum() / dof)
    else:
        psi = np.clip(residuals, -huber_k, huber_k)
        inside = float((np.abs(residuals) <= huber_k).mean())
        factor = float((psi**2).sum() / dof) / max(inside, 0.1) ** 2
    return max(1.0, factor)


def region_factor(dof: float) -> float:
    """``2 F(2, dof; 0.95) / chi2_2(0.95)``: the 95 % region of a position when the covariance's scale is
    estimated from ``dof`` degrees of freedom (Seber and Wild 1989, 5.2) instead of known.

    The reported covariance is the model's times factors estimated from the data (the residual
    variance factor from ``m - p`` residuals; in the batch report also the bootstrap's inflation
    from its replicates): the chi-square ellipse of an estimated covariance holds less than 95 %,
    the F quantile's holds 95 % (the t interval's argument in two dimensions). 10 sensors, 45
    links, 17 unknowns: 1.12; a few hundred residuals: 1.01; ``dof <= 0`` or infinite: 1.
    """
    if not (dof > 0.0) or math.isinf(dof):
        return 1.0
    return float(2.0 * special.fdtri(2.0, dof, 0.95) / special.chdtri(2.0, 0.05))


def combined_dof(*dofs: float) -> float:
    """Degrees of freedom of a product of independently estimated variance factors (Satterthwaite
    1946): their relative variances ``2 / dof`` add, so ``1 / dof = sum 1 / dof_i``. A factor with
    no degrees of freedom (``dof_i <= 0``: not estimated) or infinitely many counts as known."""
    inverse = sum(1.0 / d for d in dofs if d > 0.0 and not math.isinf(d))
    return math.inf if inverse == 0.0 else 1.0 / inverse
