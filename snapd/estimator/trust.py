"""How far to trust each position: rigidity, flip ambiguity, outlier links and nodes, biased sensors.

A 2-D node with fewer than three distinct neighbours, or a part of the graph that can move
without changing any measured distance, has no unique position (docs/estimation.md). Such
nodes keep their best estimate but are reported as not localizable, with the reason as a flag.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
from scipy.special import chdtri

from snapd.estimator.arrays import unique_ints
from snapd.estimator.model import FloatArray, IntArray, Links

# A whitened link residual beyond this is an outlier link (two-sided Gaussian p ~ 5e-4).
OUTLIER_LINK_SIGMA = 3.5
# A node whose links' whitened residuals fail a chi-square test at this level is an outlier node.
OUTLIER_NODE_P = 1e-3
# An offset this many of its standard deviations from zero (and at least BIASED_MIN_DB) is a bias.
BIASED_Z = 3.0
BIASED_MIN_DB = 3.0
# A mirror image nearer than this share of the median neighbour distance is not a second place.
FLIP_MIN_MOVE = 0.25
# Above this many nodes the exact rigidity-matrix rank is not computed (dense SVD cost).
RIGIDITY_RANK_LIMIT = 400


def neighbour_counts(links: Links) -> IntArray:
    return np.asarray(links.degree(), dtype=np.intp)


def rigidity_matrix(positions: FloatArray, i: IntArray, j: IntArray) -> sp.csr_matrix:
    """Rows ``(p_i - p_j)`` at i's columns and ``(p_j - p_i)`` at j's, one per distinct pair."""
    n = positions.shape[0]
    diff = positions[i] - positions[j]
    m = diff.shape[0]
    rows = np.repeat(np.arange(m), 4)
    cols = np.stack([2 * i, 2 * i + 1, 2 * j, 2 * j + 1], axis=1).reshape(-1)
    vals = np.stack([diff[:, 0], diff[:, 1], -diff[:, 0], -diff[:, 1]], axis=1).reshape(-1)
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, 2 * n))


def non_rigid_nodes(
    positions: FloatArray, i: IntArray, j: IntArray, active: IntArray, *, seed: int = 0
) -> tuple[int, IntArray]:
    """Rank of the rigidity matrix and the nodes that move in its non-trivial flexes.

    Evaluated at a generic realization (the estimate plus a small random perturbation, so that
    accidental collinearity does not count), over the ``active`` nodes only. Rigid iff
    rank = 2n - 3. Flexes are the null vectors orthogonal to translations and rotation; a node
    moves when its share of some flex is non-negligible.
    """
    n = active.shape[0]
    if n < 2:
        return 0, np.zeros(0, dtype=np.intp)
    local = np.full(positions.shape[0], -1, dtype=np.intp)
    local[active] = np.arange(n)
    keep = (local[i] >= 0) & (local[j] >= 0)
    li, lj = local[i[keep]], local[j[keep]]
    pair = unique_ints(np.minimum(li, lj).astype(np.int64) * n + np.maximum(li, lj))
    li, lj = (pair // n).astype(np.intp), (pair % n).astype(np.intp)
    p = positions[active]
    scale = max(float(np.ptp(p, axis=0).max()), 1.0)
    rng = np.random.default_rng(seed)
    p = p + rng.normal(0.0, 1e-3 * scale, p.shape)
    M = rigidity_matrix(p, li, lj).toarray() / scale
    _, s, Vt = np.linalg.svd(M, full_matrices=True)
    tol = 1e-8 * max(float(s[0]) if s.size else 1.0, 1e-12)
    rank = int((s > tol).sum())
    null = Vt[rank:]
    # Remove the trivial motions (x, y translation and rotation about the centroid).
    c = p - p.mean(axis=0)
    trivial = np.stack(
        [np.tile([1.0, 0.0], n), np.tile([0.0, 1.0], n), np.column_stack([-c[:, 1], c[:, 0]]).reshape(-1)]
    )
    Q, _ = np.linalg.qr(trivial.T)
    flex = null - (null @ Q) @ Q.T
    if not flex.size:
        return rank, np.zeros(0, dtype=np.intp)
    U, sv, _ = np.linalg.svd(flex.T, full_matrices=False)
    basis = U[:, sv > 1e-6]
    if not basis.size:
        return rank, np.zeros(0, dtype=np.intp)
    return rank, active[~_main_rigid_body(p, basis)]


def _main_rigid_body(p: FloatArray, flexes: FloatArray) -> npt.NDArray[np.bool_]:
    """The largest set of nodes whose mutual distances no flex changes.

    Two nodes are rigidly together when every flex leaves their distance unchanged to first
    order: ``(p_i - p_j) . (f_i - f_j) = 0``. Starting from the node rigidly together with the
    most others, the nodes that disagree with the most members are dropped until every pair left
    is together (a greedy clique): that is the main body, the rest can move against it.
    """
    n = p.shape[0]
    f = flexes.T.reshape(flexes.shape[1], n, 2)  # (k, n, 2)
    dp = p[:, None, :] - p[None, :, :]  # (n, n, 2)
    stretch = np.zeros((n, n))
    for fk in f:
        df = fk[:, None, :] - fk[None, :, :]
        stretch += np.einsum("ijk,ijk->ij", dp, df) ** 2
    scale = max(float(stretch.max()), 1e-300)
    together = stretch <= 1e-10 * scale
    seed = int(np.argmax(together.sum(axis=1)))
    main = together[seed].copy()
    while True:
        idx = np.flatnonzero(main)
        apart = (~together[np.ix_(idx, idx)]).sum(axis=1)
        if apart.max(initial=0) == 0:
            return np.asarray(main, dtype=np.bool_)
        main[idx[int(np.argmax(apart))]] = False


def flip_ambiguous(
    positions: FloatArray, links: Links, residuals: FloatArray, gain: FloatArray, node: int
) -> bool:
    """Whether ``node`` can be mirrored across the line through its neighbours at little cost.

    The node's position is reflected across the least-squares line through its neighbours; if its
    links' squared whitened residuals grow by less than 4 (a 2-sigma change), the data cannot tell
    the two places apart. ``residuals`` are the RSS-domain whitened residuals and ``gain`` is
    ``a_l / sigma_l`` per link (a change of log10 d moves the whitened prediction by ``gain``).
    """
    sel = np.flatnonzero((links.tx == node) | (links.rx == node))
    if sel.shape[0] == 0:
        return False
    other = np.where(links.tx[sel] == node, links.rx[sel], links.tx[sel])
    nb = positions[np.unique(other)]
    if nb.shape[0] < 2:
        return True
    centre = nb.mean(axis=0)
    _, _, Vt = np.linalg.svd(nb - centre)
    direction = Vt[0]
    p = positions[node] - centre
    mirrored = centre + 2.0 * (p @ direction) * direction - p
    # A mirror image close to the node itself is the same place, not an ambiguity.
    if float(np.hypot(*(mirrored - positions[node]))) < FLIP_MIN_MOVE * float(
        np.median(np.hypot(*(nb - positions[node]).T))
    ):
        return False
    d_now = np.hypot(*(positions[node] - positions[other]).T)
    d_flip = np.hypot(*(mirrored - positions[other]).T)
    # Linearized in log-distance: the residual changes by sigma_cost * log10 ratio.
    change = residuals[sel] - gain[sel] * np.log10(np.maximum(d_flip, 1e-6) / np.maximum(d_now, 1e-6))
    return float((change**2).sum() - (residuals[sel] ** 2).sum()) < 4.0


def flip_ambiguous_nodes(
    positions: FloatArray, links: Links, residuals: FloatArray, gain: FloatArray
) -> npt.NDArray[np.bool_]:
    """``flip_ambiguous`` for every node at once, (n,) bool (vectorized: a per-node loop costs
    seconds on large networks).

    The line through a node's neighbours is the principal axis of their scatter matrix (the
    eigenvector of its larger eigenvalue, the first right singular vector of the centred points).
    """
    n = positions.shape[0]
    end = np.concatenate([links.tx, links.rx])  # the node whose mirror image is tested
    far = np.concatenate([links.rx, links.tx])  # the other end of the link
    res = np.concatenate([residuals, residuals])
    gl = np.concatenate([gain, gain])
    key = unique_ints(end.astype(np.int64) * n + far)
    node, nb = (key // n).astype(np.intp), (key % n).astype(np.intp)
    count = np.bincount(node, minlength=n).astype(np.float64)
    has = count > 0
    safe = np.maximum(count, 1.0)
    centre = (
        np.stack([np.bincount(node, positions[nb, a], minlength=n) for a in (0, 1)], axis=1) / safe[:, None]
    )
    q = positions[nb] - centre[node]
    sxx = np.bincount(node, q[:, 0] * q[:, 0], minlength=n)
    sxy = np.bincount(node, q[:, 0] * q[:, 1], minlength=n)
    syy = np.bincount(node, q[:, 1] * q[:, 1], minlength=n)
    top = 0.5 * (sxx + syy) + np.sqrt((0.5 * (sxx - syy)) ** 2 + sxy**2)
    u = np.stack([sxy, top - sxx], axis=1)
    v = np.stack([top - syy, sxy], axis=1)
    direction = np.where((np.hypot(*u.T) >= np.hypot(*v.T))[:, None], u, v)
    length = np.hypot(*direction.T)
    direction = np.where((length > 0.0)[:, None], direction / np.maximum(length, 1e-300)[:, None], [1.0, 0.0])
    p = positions - centre
    mirrored = centre + 2.0 * (p * direction).sum(axis=1)[:, None] * direction - p
    # The median distance to the distinct neighbours, per node.
    dist = np.hypot(*(positions[nb] - positions[node]).T)
    order = np.lexsort((dist, node))
    first = np.concatenate([[0], np.cumsum(np.bincount(node, minlength=n))[:-1]])
    c = count.astype(np.intp)
    lo = first + np.maximum(c - 1, 0) // 2
    hi = first + c // 2
    sorted_dist = dist[order]
    median = np.where(
        has,
        0.5 * (sorted_dist[np.minimum(lo, len(dist) - 1)] + sorted_dist[np.minimum(hi, len(dist) - 1)]),
        0.0,
    )
    same_place = np.hypot(*(mirrored - positions).T) < FLIP_MIN_MOVE * median
    d_now = np.hypot(*(positions[end] - positions[far]).T)
    d_flip = np.hypot(*(mirrored[end] - positions[far]).T)
    change = res - gl * np.log10(np.maximum(d_flip, 1e-6) / np.maximum(d_now, 1e-6))
    growth = np.bincount(end, change**2 - res**2, minlength=n)
    linked = np.bincount(end, minlength=n) > 0
    out = linked & ((count < 2) | (~same_place & (growth < 4.0)))
    return np.asarray(out, dtype=np.bool_)


def outlier_links(residuals: FloatArray) -> IntArray:
    """Indices of links whose whitened residual exceeds OUTLIER_LINK_SIGMA."""
    return np.flatnonzero(np.abs(residuals) > OUTLIER_LINK_SIGMA).astype(np.intp)


def node_residuals(links: Links, residuals: FloatArray) -> tuple[FloatArray, IntArray]:
    """Per node: sum of squared whitened residuals of its links, and the number of its links."""
    n = links.n_nodes
    sq = residuals * residuals
    ss = np.bincount(links.tx, weights=sq, minlength=n) + np.bincount(links.rx, weights=sq, minlength=n)
    k = np.bincount(links.tx, minlength=n) + np.bincount(links.rx, minlength=n)
    return ss.astype(np.float64), k.astype(np.intp)


def outlier_nodes(links: Links, residuals: FloatArray) -> IntArray:
    """Nodes whose links' squared residuals fail a chi-square test (p < OUTLIER_NODE_P)."""
    ss, k = node_residuals(links, residuals)
    limit = chdtri(np.maximum(k, 1), OUTLIER_NODE_P)  # the chi-square quantile with tail p
    return np.flatnonzero((k > 0) & (ss > limit)).astype(np.intp)


def biased_nodes(offset: FloatArray, offset_std: FloatArray) -> IntArray:
    """Nodes whose estimated offset is significant and at least BIASED_MIN_DB."""
    z = np.abs(offset) / np.maximum(offset_std, 1e-12)
    return np.flatnonzero((z > BIASED_Z) & (np.abs(offset) >= BIASED_MIN_DB)).astype(np.intp)


def asymmetry(links: Links) -> tuple[FloatArray, FloatArray]:
    """Each node's transmit minus receive offset, ``t_i - r_i``, from the difference of each
    pair's two directions alone, and its std; nan where no pair has both directions.

    ``z_ij - z_ji = (t_i - r_i) - (t_j - r_j) + noise``: no layout enters, and a link's shadowing,
    shared by both directions, cancels, so a hot transmitter (or a deaf receiver) shows far more
    sharply here than in the offsets' own std. Least squares over the pairs (a graph Laplacian),
    centred on the nodes' median (a few biased sensors, most not); the noise's scale is the
    differences' own scatter around the fit (in the readings' unit)."""
    n = links.n_nodes
    key = links.tx.astype(np.int64) * n + links.rx
    order = np.argsort(key)
    reverse = links.rx.astype(np.int64) * n + links.tx
    at = np.searchsorted(key[order], reverse)
    at = np.minimum(at, key.shape[0] - 1)
    has = (key[order][at] == reverse) & (links.tx < links.rx)
    i, j = links.tx[has], links.rx[has]
    delta = links.mean[has] - links.mean[order][at[has]]
    u = np.full(n, np.nan)
    std = np.full(n, np.nan)
    involved = unique_ints(np.concatenate([i, j]))
    dof = delta.shape[0] - (involved.shape[0] - 1)
    if involved.shape[0] < 3 or dof < 2:
        return u, std
    L = np.zeros((n, n))
    np.add.at(L, (i, i), 1.0)
    np.add.at(L, (j, j), 1.0)
    np.add.at(L, (i, j), -1.0)
    np.add.at(L, (j, i), -1.0)
    b = np.zeros(n)
    np.add.at(b, i, delta)
    np.add.at(b, j, -delta)
    Lp = np.linalg.pinv(L)
    fit = Lp @ b
    r = delta - (fit[i] - fit[j])
    scale2 = float(r @ r) / dof
    u[involved] = fit[involved] - float(np.median(fit[involved]))
    std[involved] = np.sqrt(scale2 * np.maximum(np.diag(Lp)[involved], 0.0))
    return u, std
