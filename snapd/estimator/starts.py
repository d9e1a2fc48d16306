"""Initial layouts for the batch solve: the paper's trilateration, classical MDS, MDS-MAP, SMACOF.

Every start works on *pair ranges*: one distance per unordered pair of sensors, from the RSSI
averaged in dB (docs/estimation.md: average in dB, not in metres) and eq. 1 inverted. Positions come
back as an (n, 2) array in node index order, in an arbitrary rigid frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import qdldl
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from snapd.estimator.model import Channel, FloatArray, IntArray, Links

# Above this many nodes MDS-MAP uses landmarks (shortest paths from L nodes only, not all n).
LANDMARK_THRESHOLD = 1500
LANDMARKS = 60


@dataclass(frozen=True, slots=True)
class PairRanges:
    """One range per unordered pair: ``i < j`` node indices and the distance in metres."""

    n_nodes: int
    i: IntArray
    j: IntArray
    d: FloatArray

    def matrix(self) -> sp.csr_matrix:
        """Symmetric sparse distance matrix (absent pairs are structural zeros)."""
        m = sp.coo_matrix((self.d, (self.i, self.j)), shape=(self.n_nodes, self.n_nodes))
        return sp.csr_matrix(m + m.T)


def pair_ranges(links: Links, channel: Channel, rssi: FloatArray | None = None) -> PairRanges:
    """Invert eq. 1 per link (``log10 d = (s - c) / a``) and average both directions in log10 d.

    ``rssi`` replaces ``links.mean`` when given (e.g. the paper's mean of the first five readings).
    """
    s = links.mean if rssi is None else rssi
    logd = (s - channel.c) / channel.a
    n = links.n_nodes
    a = np.minimum(links.tx, links.rx)
    b = np.maximum(links.tx, links.rx)
    key = a.astype(np.int64) * n + b
    uniq, inv = np.unique(key, return_inverse=True)
    mean_logd = np.bincount(inv, weights=logd) / np.bincount(inv)
    return PairRanges(
        n_nodes=n,
        i=(uniq // n).astype(np.intp),
        j=(uniq % n).astype(np.intp),
        d=np.asarray(10.0**mean_logd, dtype=np.float64),
    )


def _circle_intersection(d1: float, d2: float, base: float) -> tuple[float, float]:
    """Eq. 2-3: a point at d1 from (0, 0) and d2 from (base, 0), y >= 0.

    When the circles miss each other (noisy ranges), x is clipped to [-d1, d1] and y = 0: the
    point of the first circle nearest the second, instead of an x far outside both circles.
    """
    x = (d1 * d1 - d2 * d2 + base * base) / (2.0 * base)
    x = min(max(x, -d1), d1)
    y2 = d1 * d1 - x * x
    return x, float(np.sqrt(y2)) if y2 > 0.0 else 0.0


def trilateration(ranges: PairRanges) -> FloatArray:
    """The paper's sequential trilateration (eq. 2-3) from node indices 0, 1, 2 (sensors 1, 2, 3).

    Sensor 1 at (0, 0), sensor 2 at (d12, 0), sensor 3 with y > 0; every other sensor from d1k
    and d2k, the sign of y chosen so that its distance to sensor 3 is closer to d3k. A sensor
    without ranges to both sensors 1 and 2 is placed by linearized multilateration from three or
    more already-placed neighbours, or at the mean of its placed neighbours (an extension: the
    paper's network was complete).
    """
    n = ranges.n_nodes
    D = ranges.matrix().toarray() if n <= 4000 else None
    if D is None:
        raise ValueError("trilateration is for small, complete networks (use mds-map)")
    pos = np.zeros((n, 2))
    placed = np.zeros(n, dtype=bool)
    if n == 1:
        return pos
    d12 = D[0, 1]
    if d12 <= 0.0:
        # Sensors 1 and 2 have no range: no frame to trilaterate in.
        return mds_map(ranges)
    pos[1] = (d12, 0.0)
    placed[:2] = True
    for k in range(2, n):
        d1, d2 = D[0, k], D[1, k]
        if d1 <= 0.0 or d2 <= 0.0:
            continue
        x, y = _circle_intersection(d1, d2, d12)
        if k > 2 and D[2, k] > 0.0:
            # The d3k test: keep the intersection whose distance to sensor 3 matches d3k best.
            up = abs(np.hypot(x - pos[2, 0], y - pos[2, 1]) - D[2, k])
            down = abs(np.hypot(x - pos[2, 0], -y - pos[2, 1]) - D[2, k])
            y = y if up <= down else -y
        pos[k] = (x, y)
        placed[k] = True
    for _ in range(n):
        todo = [k for k in range(n) if not placed[k]]
        if not todo:
            break
        progress = False
        for k in todo:
            nb = np.flatnonzero((D[k] > 0.0) & placed)
            if nb.shape[0] >= 3:
                pos[k] = _multilaterate(pos[nb], D[k, nb])
            elif nb.shape[0] > 0:
                pos[k] = pos[nb].mean(axis=0) + 0.1 * (k % 7 - 3)
            else:
                continue
            placed[k] = True
            progress = True
        if not progress:
            break
    return pos


def _multilaterate(anchors: FloatArray, d: FloatArray) -> FloatArray:
    """Least-squares position from ranges to known points (linearized against the first one)."""
    A = 2.0 * (anchors[1:] - anchors[0])
    b = d[0] ** 2 - d[1:] ** 2 + (anchors[1:] ** 2).sum(axis=1) - (anchors[0] ** 2).sum()
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    return np.asarray(sol, dtype=np.float64)


# Above this many nodes classical MDS finds its two eigenpairs by Lanczos iteration (ARPACK).
LANCZOS_MDS_LIMIT = 200


def classical_mds(D: FloatArray) -> FloatArray:
    """Classical (Torgerson) MDS of a full distance matrix: the top two of the double-centred -D²/2.

    The centring subtracts row and column means (O(n²), not two dense products) and only the two
    largest eigenpairs are computed, by Lanczos iteration above LANCZOS_MDS_LIMIT nodes: a few
    dozen matrix-vector products instead of a dense eigendecomposition, whose BLAS threads contend
    on a loaded machine (docs/benchmarks.md, "Measurements behind the estimator's choices").
    """
    n = D.shape[0]
    D2 = D * D
    col = D2.mean(axis=0)
    B = -0.5 * (D2 - col[None, :] - D2.mean(axis=1)[:, None] + col.mean())
    if n > LANCZOS_MDS_LIMIT:
        start = np.random.default_rng(0).standard_normal(n)  # fixed: the same layout every run
        w, V = spla.eigsh(B, k=2, which="LA", v0=start)
    elif n > 2:
        w, V = scipy.linalg.eigh(B, subset_by_index=[n - 2, n - 1])
    else:
        w, V = np.linalg.eigh(B)
    top = np.argsort(w)[::-1][:2]
    return np.asarray(V[:, top] * np.sqrt(np.maximum(w[top], 0.0)), dtype=np.float64)


def _components(ranges: PairRanges) -> tuple[int, IntArray]:
    count, labels = csgraph.connected_components(ranges.matrix(), directed=False)
    return int(count), np.asarray(labels, dtype=np.intp)


def mds_map(ranges: PairRanges, *, landmarks: int | None = None, seed: int = 0) -> FloatArray:
    """MDS on shortest-path distances (MDS-MAP); classical MDS when the graph is complete.

    Above ``LANDMARK_THRESHOLD`` nodes (or with ``landmarks`` given) it is landmark MDS: shortest
    paths from a few farthest-point landmarks only, classical MDS of the landmarks and distance-based
    triangulation of the rest (de Silva and Tenenbaum 2004). Disconnected parts are laid out each on
    its own and placed side by side (their relative placement is unknowable).
    """
    n = ranges.n_nodes
    count, labels = _components(ranges)
    if count > 1:
        pos = np.zeros((n, 2))
        offset = 0.0
        for c in range(count):
            idx = np.flatnonzero(labels == c)
            sub = _subranges(ranges, idx)
            p = mds_map(sub, landmarks=landmarks, seed=seed) if idx.shape[0] > 1 else np.zeros((1, 2))
            p = p - p.min(axis=0)
            p[:, 0] += offset
            offset = float(p[:, 0].max()) + 10.0
            pos[idx] = p
        return pos
    G = ranges.matrix()
    use_landmarks = landmarks is not None or n > LANDMARK_THRESHOLD
    if not use_landmarks:
        if ranges.d.shape[0] == n * (n - 1) // 2:
            return classical_mds(G.toarray())
        D = csgraph.shortest_path(G, method="D", directed=False)
        return classical_mds(np.asarray(D))
    L = min(landmarks or LANDMARKS, n)
    chosen = [int(np.random.default_rng(seed).integers(n))]
    # G is symmetric (``PairRanges.matrix``): as a directed graph it is the same graph, and
    # scipy then skips the transpose it builds for every undirected call (2.5 against 3.6 ms a
    # landmark at N = 10,000, the same distances).
    far = np.asarray(csgraph.dijkstra(G, directed=True, indices=chosen[0]))
    rows = [far]
    mind = far.copy()
    for _ in range(L - 1):
        nxt = int(np.argmax(mind))
        chosen.append(nxt)
        row = np.asarray(csgraph.dijkstra(G, directed=True, indices=nxt))
        rows.append(row)
        mind = np.minimum(mind, row)
    DL = np.vstack(rows)  # (L, n)
    land = DL[:, chosen]
    Lm = land.shape[0]
    Jc = np.eye(Lm) - 1.0 / Lm
    B = -0.5 * Jc @ (land**2) @ Jc
    w, V = np.linalg.eigh(B)
    top = np.argsort(w)[::-1][:2]
    lam = np.maximum(w[top], 1e-12)
    # Distance-based triangulation: x = -1/2 pinv(L) (delta - mean delta of the landmarks).
    pinv = V[:, top].T / np.sqrt(lam)[:, None]
    delta = DL**2
    mean_land = (land**2).mean(axis=1)
    return np.asarray((-0.5 * pinv @ (delta - mean_land[:, None])).T, dtype=np.float64)


def _subranges(ranges: PairRanges, idx: IntArray) -> PairRanges:
    local = np.full(ranges.n_nodes, -1, dtype=np.intp)
    local[idx] = np.arange(idx.shape[0])
    keep = (local[ranges.i] >= 0) & (local[ranges.j] >= 0)
    return PairRanges(idx.shape[0], local[ranges.i[keep]], local[ranges.j[keep]], ranges.d[keep])


def _net(i: IntArray, j: IntArray, push: FloatArray, n: int) -> FloatArray:
    """Per node, the pushes of the pairs it is first in minus those it is second in."""
    return np.asarray(np.bincount(i, push, minlength=n) - np.bincount(j, push, minlength=n), dtype=np.float64)


def _grounded_solver(V: sp.csc_matrix) -> Callable[[FloatArray], FloatArray]:
    """Solves with the grounded weighted Laplacian (symmetric positive definite on a connected
    graph): ``L D L'`` (QDLDL) factorized once, sparse LU should it find a zero pivot."""
    try:
        factor = qdldl.Solver(sp.triu(V, format="csc"), upper=True)
    except RuntimeError:
        lu = spla.splu(V)
        return lambda b: np.asarray(lu.solve(b), dtype=np.float64)
    return lambda b: np.asarray(factor.solve(b), dtype=np.float64)


def _lengths(dx: FloatArray, dy: FloatArray) -> FloatArray:
    """``sqrt(dx² + dy²)`` per pair: within an ulp of ``np.hypot`` (the layout's coordinates are
    metres, far from over- and underflow), 6x faster (0.23 against 1.44 ms at N = 10,000's 71,260
    pairs): SMACOF takes it 301 times."""
    return np.asarray(np.sqrt(dx * dx + dy * dy), dtype=np.float64)


def smacof(
    ranges: PairRanges,
    start: FloatArray,
    *,
    weight_power: float = 2.0,
    iterations: int = 300,
    tol: float = 1e-6,
) -> FloatArray:
    """Weighted SMACOF on the measured pairs: minimizes sum w_ij (|p_i - p_j| - d_ij)².

    ``w_ij = d_ij ** -weight_power``: 2 matches log-normal ranges (std proportional to d), 0 is
    the unweighted stress of scikit-learn's SMACOF. The Guttman transform solves with the
    weighted Laplacian V, factorized once (sparse L D L', one node grounded): cost per iteration is
    linear in the number of pairs. A disconnected graph is refined one connected part at a time,
    each part keeping its start centroid (their relative placement is unknowable); parts of fewer
    than three nodes keep their start.
    """
    n = ranges.n_nodes
    if n < 3:
        return start.copy()
    count, labels = _components(ranges)
    if count > 1:
        out = start.copy()
        for c in range(count):
            idx = np.flatnonzero(labels == c)
            if idx.shape[0] >= 3:
                part = smacof(
                    _subranges(ranges, idx),
                    start[idx],
                    weight_power=weight_power,
                    iterations=iterations,
                    tol=tol,
                )
                out[idx] = part + start[idx].mean(axis=0)
        return out
    w = ranges.d ** (-weight_power) if weight_power else np.ones_like(ranges.d)
    i, j = ranges.i, ranges.j
    W = sp.coo_matrix((w, (i, j)), shape=(n, n))
    W = sp.csr_matrix(W + W.T)
    V = sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W
    solve = _grounded_solver(sp.csc_matrix(V[1:, 1:]))
    # The coordinates as two contiguous columns: every step gathers, scatters and solves per axis.
    x = start[:, 0] - start[0, 0]
    y = start[:, 1] - start[0, 1]
    wd = w * ranges.d
    dx, dy = x[i] - x[j], y[i] - y[j]
    dd = _lengths(dx, dy)
    prev = float((w * (dd - ranges.d) ** 2).sum())
    for _ in range(iterations):
        # The Guttman right-hand side B(X) X, row i = sum_j b_ij (x_i - x_j), gathered per pair
        # (no sparse matrix built per iteration: the conversions cost more than the arithmetic).
        bij = wd / np.maximum(dd, 1e-12)
        px, py = bij * dx, bij * dy
        x = np.concatenate([[0.0], solve(_net(i, j, px, n)[1:])])
        y = np.concatenate([[0.0], solve(_net(i, j, py, n)[1:])])
        dx, dy = x[i] - x[j], y[i] - y[j]
        dd = _lengths(dx, dy)
        cur = float((w * (dd - ranges.d) ** 2).sum())
        if prev - cur <= tol * max(prev, 1e-12):
            break
        prev = cur
    X = np.column_stack([x, y])
    return np.asarray(X - X.mean(axis=0), dtype=np.float64)
