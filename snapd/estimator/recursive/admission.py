"""Group admission for the recursive estimator: sensors that the localized ones fix only together.

Sequential admission (a sensor with three links to localized ones, multilaterated) is the paper's
trilateration. On a sparse network it stalls: in a round of ``make_network(160, degree=10,
seed=4)`` (benchmarks/recursive_relinearize.py) it reaches 43 sensors, every one of the rest
short of three links into the localized set however many links the round brings, while the batch
solve localizes 151 (docs/benchmarks.md). What the batch solve localizes is a rigid graph, not a
trilateration order: two sensors with two links each to localized sensors and one between them
are fixed (five distances, four unknowns), neither on its own.

``fixed_groups`` finds, among the sensors not yet localized, those the localized set (a rigid body:
it was laid out from a rigid core and grown by fixed sensors only) holds rigidly: the localized
sensors pinned, the rigidity matrix of the links of the candidates at a generic (random)
realization, a candidate fixed when no infinitesimal motion moves it. Every sensor admitted so has
``min_links`` links into the localized set and its group (as a sensor admitted alone), and each
group touches at least three localized sensors (two would leave the whole group a mirror image
across their line). ``place_group`` lays a group out: MDS-MAP and SMACOF of the ranges among the
group and the localized sensors it touches, fitted onto those sensors' positions, then a robust
least-squares solve of the group's positions against its links with the localized ones held.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Mapping
from typing import TypeAlias

import numpy as np
import scipy.sparse as sp

from snapd.estimator.coordinates import procrustes
from snapd.estimator.model import LN10, FloatArray
from snapd.estimator.recursive.links import LinkKey
from snapd.estimator.robust import HUBER_K
from snapd.estimator.starts import PairRanges, mds_map, smacof

# ``fixed_nodes``'s answers by (candidates, links among them and into the body).
RigidityCache: TypeAlias = dict[tuple[tuple[int, ...], int], list[int]]
# A candidate's share of the rigidity matrix's null space below this: no motion moves it.
FIXED_TOL = 1e-6
# The rigidity matrix's singular values below this share of the largest count as zero.
RANK_TOL = 1e-9
# The least-squares placement's iterations (function evaluations) per start.
PLACE_EVALUATIONS = 50
# Groups up to this many sensors are solved with a dense Jacobian (exact trust-region steps: an SVD
# each, 2 s for a group of 80 at a late bootstrap; beyond, LSMR on the sparse one).
DENSE_GROUP = 30
# At most this many candidates go into one rigidity matrix (a dense SVD, O(links x sensors²)): a
# larger connected part is cut to the candidates nearest the localized sensors (by links), and the
# rest wait for the next search. What the cut part fixes, the whole would fix too.
GROUP_LIMIT = 200


def _prune(cand: set[int], body: Collection[int], neighbours: Callable[[int], set[int]], k: int) -> None:
    """Drop, until none is left, candidates with fewer than ``k`` links into ``body`` and ``cand``."""
    queue = list(cand)
    while queue:
        u = queue.pop()
        if u not in cand:
            continue
        nb = neighbours(u)
        if sum(1 for p in nb if p in cand or p in body) >= k:
            continue
        cand.discard(u)
        queue.extend(p for p in nb if p in cand)


def _components(cand: set[int], neighbours: Callable[[int], set[int]]) -> list[list[int]]:
    """The connected parts of ``cand`` by links among candidates (sorted, in order of lowest id)."""
    seen: set[int] = set()
    parts: list[list[int]] = []
    for start in sorted(cand):
        if start in seen:
            continue
        seen.add(start)
        part, stack = [], [start]
        while stack:
            u = stack.pop()
            part.append(u)
            for p in neighbours(u):
                if p in cand and p not in seen:
                    seen.add(p)
                    stack.append(p)
        parts.append(sorted(part))
    return parts


def _nearest(
    part: list[int], body: Collection[int], neighbours: Callable[[int], set[int]], limit: int
) -> list[int]:
    """At most ``limit`` sensors of ``part``: breadth first from those with the most links into ``body``."""
    inside = set(part)
    grip = {u: sum(1 for p in neighbours(u) if p in body) for u in part}
    queue = sorted((u for u in part if grip[u]), key=lambda u: (-grip[u], u))
    chosen = dict.fromkeys(queue[:limit])
    at = 0
    order = list(chosen)
    while len(chosen) < limit and at < len(order):
        for p in sorted(neighbours(order[at])):
            if p in inside and p not in chosen and len(chosen) < limit:
                chosen[p] = None
                order.append(p)
        at += 1
    return sorted(chosen)


def fixed_nodes(
    group: list[int],
    body: Collection[int],
    neighbours: Callable[[int], set[int]],
    *,
    seed: int = 0,
    cache: RigidityCache | None = None,
) -> list[int]:
    """The sensors of ``group`` that no infinitesimal motion moves with ``body`` pinned, at a
    generic (seeded random) realization of the group and of the body sensors it touches.

    ``cache`` keeps the answer by (group, number of its links into itself and ``body``): the body
    and the links only grow, so the same count is the same rigidity matrix."""
    local = {u: k for k, u in enumerate(group)}
    ring: dict[int, int] = {}
    rows: list[tuple[int, int]] = []  # (local u, local v >= 0 a candidate, or -1 - ring index)
    for u in group:
        for p in neighbours(u):
            if p in local:
                if p > u:
                    rows.append((local[u], local[p]))
            elif p in body:
                rows.append((local[u], -1 - ring.setdefault(p, len(ring))))
    if not rows:
        return []
    key = (tuple(group), len(rows))
    if cache is not None and key in cache:
        return cache[key]
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0.0, 1.0, size=(len(group), 2))
    pinned = rng.uniform(0.0, 1.0, size=(max(len(ring), 1), 2))
    M = np.zeros((len(rows), 2 * len(group)))
    for r, (u, v) in enumerate(rows):
        other = pos[v] if v >= 0 else pinned[-1 - v]
        diff = pos[u] - other
        M[r, 2 * u : 2 * u + 2] = diff
        if v >= 0:
            M[r, 2 * v : 2 * v + 2] = -diff
    _, s, Vt = np.linalg.svd(M, full_matrices=True)
    rank = int((s > RANK_TOL * max(float(s[0]), 1e-300)).sum())
    null = Vt[rank:].reshape(-1, len(group), 2)
    moves = np.sqrt((null**2).sum(axis=(0, 2))) if null.size else np.zeros(len(group))
    fixed = [u for u in group if moves[local[u]] < FIXED_TOL]
    if cache is not None:
        cache[key] = fixed
    return fixed


def fixed_groups(
    pending: Iterable[int],
    body: Collection[int],
    neighbours: Callable[[int], set[int]],
    *,
    min_links: int = 3,
    min_ring: int = 3,
    limit: int = GROUP_LIMIT,
    seed: int = 0,
    cache: RigidityCache | None = None,
) -> list[list[int]]:
    """Groups of ``pending`` sensors that ``body`` (the localized sensors, a rigid body) fixes: each
    sensor with ``min_links`` links into ``body`` and its group, rigidly held (``fixed_nodes``), and
    the group linked to at least ``min_ring`` body sensors. Groups in order of lowest id; at most
    ``limit`` candidates of each connected part are looked at (``GROUP_LIMIT``). ``cache``: the
    answers of ``fixed_nodes``; only those this search asked for are kept in it."""
    cand = set(pending)
    store: RigidityCache = cache if cache is not None else {}
    asked: set[tuple[int, ...]] = set()
    while True:
        _prune(cand, body, neighbours, min_links)
        groups: list[list[int]] = []
        shrunk = False
        for whole in _components(cand, neighbours):
            part = whole if len(whole) <= limit else _nearest(whole, body, neighbours, limit)
            cand.difference_update(set(whole) - set(part))
            asked.add(tuple(part))
            fixed = fixed_nodes(part, body, neighbours, seed=seed, cache=store)
            if len(fixed) < len(whole):
                cand.difference_update(set(part) - set(fixed))
                shrunk = True
            groups.append(fixed)
        if not shrunk:
            break
    for stale in [key for key in store if key[0] not in asked]:
        del store[stale]
    return [g for g in groups if len({p for u in g for p in neighbours(u) if p in body}) >= min_ring]


def place_group(
    group: list[int],
    known: Mapping[int, FloatArray],
    ranges: Mapping[LinkKey, float],
    gains: Mapping[LinkKey, float],
) -> FloatArray:
    """Positions (len(group), 2) for ``group`` given the positions of the localized sensors it links
    to (``known``): the best of MDS-MAP and SMACOF layouts of the ranges among them, each fitted
    onto ``known`` (reflection allowed) and refined by robust least squares on the log ranges
    (each link weighted by ``gains``, ``|a| / sigma`` of its channel; the known sensors held)."""
    nodes = list(group) + sorted(known)
    local = {u: k for k, u in enumerate(nodes)}
    pairs = [(u, v) for (u, v) in ranges if u in local and v in local and (u in group or v in group)]
    inside = [(u, v) for (u, v) in ranges if u in local and v in local]
    layout_ranges = PairRanges(
        n_nodes=len(nodes),
        i=np.array([local[u] for u, _ in inside], dtype=np.intp),
        j=np.array([local[v] for _, v in inside], dtype=np.intp),
        d=np.array([ranges[p] for p in inside], dtype=np.float64),
    )
    k = len(group)
    fixed = np.array([known[u] for u in nodes[k:]], dtype=np.float64)
    gi = np.array([local[u] for u, _ in pairs], dtype=np.intp)
    gj = np.array([local[v] for _, v in pairs], dtype=np.intp)
    log_d = np.log10(np.array([ranges[p] for p in pairs], dtype=np.float64))
    w = np.array([gains[p] for p in pairs], dtype=np.float64)

    m = len(pairs)
    # The Jacobian's sparsity: each link's row has the two columns of each free end.
    free_i, free_j = gi < k, gj < k
    rows = np.concatenate([np.repeat(np.flatnonzero(free_i), 2), np.repeat(np.flatnonzero(free_j), 2)])
    cols = np.concatenate(
        [(2 * gi[free_i, None] + np.arange(2)).reshape(-1), (2 * gj[free_j, None] + np.arange(2)).reshape(-1)]
    )

    def residuals(z: FloatArray) -> FloatArray:
        pos = np.vstack([z.reshape(k, 2), fixed])
        d = np.maximum(np.hypot(*(pos[gi] - pos[gj]).T), 1e-6)
        return np.asarray(w * (np.log10(d) - log_d), dtype=np.float64)

    dense = k <= DENSE_GROUP

    def jacobian(z: FloatArray) -> sp.csr_matrix | FloatArray:
        pos = np.vstack([z.reshape(k, 2), fixed])
        diff = pos[gi] - pos[gj]
        d2 = np.maximum((diff**2).sum(axis=1), 1e-12)
        g = (w / (LN10 * d2))[:, None] * diff  # d r / d p_i; d r / d p_j is its negative
        vals = np.concatenate([g[free_i].reshape(-1), -g[free_j].reshape(-1)])
        if dense:
            J = np.zeros((m, 2 * k))
            np.add.at(J, (rows, cols), vals)
            return J
        return sp.csr_matrix((vals, (rows, cols)), shape=(m, 2 * k))

    # scipy.optimize (0.13 s to import) only here: `snapd locate` imports this module through
    # snapd.estimator and never places a sensor this way.
    from scipy.optimize import least_squares

    base = mds_map(layout_ranges)
    best: tuple[float, FloatArray] | None = None
    for layout in (base, smacof(layout_ranges, base)):
        fit = procrustes(layout[k:], fixed)
        z0 = fit.apply(layout)[:k].reshape(-1)
        sol = least_squares(
            residuals,
            z0,
            jac=jacobian,
            loss="huber",
            f_scale=HUBER_K,
            max_nfev=PLACE_EVALUATIONS,
            tr_solver="exact" if dense else "lsmr",
        )
        cost = float(sol.cost)
        if np.all(np.isfinite(sol.x)) and (best is None or cost < best[0]):
            best = (cost, np.asarray(sol.x, dtype=np.float64))
    assert best is not None
    return best[1].reshape(k, 2)
