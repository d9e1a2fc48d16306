"""Local moves after the multi-start: one node relocated, re-solved, kept when the cost drops.

A small network solved from MDS-type starts often ends folded one node (or two) at a time: a
node sits at the mirror image of its true place, or in a second low of its own links' cost, and
no gradient step takes it across the ridge between the two. The moves here try each node at the
other lows of its own links' cost with every other node held (a grid over the layout's extent,
the solve's own loss), and at its mirror image across the line through its two nearest
neighbours; a move that lowers the node's own cost is re-solved in full (Levenberg-Marquardt on
the whole state) and kept when the total cost drops. Passes repeat until one keeps nothing, within
a budget of full solves.

Gated by size (``SEARCH_LIMIT``): small networks are the ones that fold this way, and each pass
costs one grid per node and a full solve per promising move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.model import MIN_DISTANCE_M, FloatArray, IntArray

# Networks up to this many active nodes get the local moves (docs/benchmarks.md, "Served positions").
# At 30 sensors (the suite's simulated channels) they found lower costs that were farther from the
# truth where the channel departs from the model (antenna #2 1.33 -> 1.62 m anchor-free, heavy
# tails #2 0.75 -> 0.96 m anchored), so they stop well below that.
SEARCH_LIMIT = 16
# Grid points per side over the layout's bounding box (padded by PAD of its size).
GRID = 41
PAD = 0.25
# Per node, at most this many candidate places (its grid's lowest local minima, then its mirror).
CANDIDATES = 3
# A candidate is re-solved in full only when the node's own cost there is within this much of its
# cost at its current place (whitened cost units: the other nodes' re-fit can pay for the rest).
SLACK = 2.0
# At most this many full solves per search, and passes over all nodes.
MAX_SOLVES = 80
MAX_PASSES = 4
# A move is kept when it lowers the total cost by more than this (relative).
MIN_GAIN = 1e-6


@dataclass(frozen=True, slots=True)
class SearchOutcome:
    """What the search did: the (possibly improved) solve, moves kept and full solves spent."""

    result: solver.BatchResult
    kept: int
    solves: int


def _node_links(p: solver.Problem, node: int) -> tuple[IntArray, IntArray]:
    """The links at ``node`` and, per link, its other end."""
    links = p.links
    sel = np.flatnonzero((links.tx == node) | (links.rx == node)).astype(np.intp)
    other = np.where(links.tx[sel] == node, links.rx[sel], links.tx[sel]).astype(np.intp)
    return sel, other


def node_costs(p: solver.Problem, result: solver.BatchResult, node: int, places: FloatArray) -> FloatArray:
    """The cost of ``node``'s own links (the solve's loss: Huber, least squares or the excess-loss
    mixture) with the node at each of ``places`` (k, 2) and everything else (positions, offsets)
    as in ``result``."""
    sel, other = _node_links(p, node)
    if sel.shape[0] == 0:
        return np.zeros(places.shape[0])
    links, channel = p.links, p.channel
    a = np.broadcast_to(channel.a, (links.size,))[sel]
    c = np.broadcast_to(channel.c, (links.size,))[sel]
    if p.offsets:
        t, r = result.tx_offset, result.rx_offset
        tx, rx = links.tx[sel], links.rx[sel]
        direct = t[tx] + r[rx]
        both = 0.5 * (direct + t[rx] + r[tx])
        c = c + np.where(links.symmetric[sel], both, direct)
    far = result.positions[other]  # (s, 2)
    d = np.hypot(places[:, None, 0] - far[None, :, 0], places[:, None, 1] - far[None, :, 1])
    pred = c[None, :] + a[None, :] * np.log10(np.maximum(d, MIN_DISTANCE_M))
    e = (links.mean[sel][None, :] - pred) / p.sigma[sel][None, :]
    if p.excess is not None:  # the walls' excess-loss mixture, when the solve uses it
        return np.asarray(p.excess.costs(e.ravel()).reshape(e.shape).sum(axis=1), dtype=np.float64)
    k = p.huber_k
    if k is None:
        return np.asarray(0.5 * (e * e).sum(axis=1), dtype=np.float64)
    ae = np.abs(e)
    return np.asarray(np.where(ae <= k, 0.5 * e * e, k * ae - 0.5 * k * k).sum(axis=1), dtype=np.float64)


def _grid(positions: FloatArray) -> tuple[FloatArray, int]:
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))
    lo = lo - PAD * span
    hi = hi + PAD * span
    xs = np.linspace(lo[0], hi[0], GRID)
    ys = np.linspace(lo[1], hi[1], GRID)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()]), GRID


def _local_minima(cost: FloatArray, side: int) -> IntArray:
    """Flat indices of the grid's strict-ish local minima (8-neighbourhood), lowest first."""
    g = cost.reshape(side, side)
    padded = np.pad(g, 1, constant_values=np.inf)
    is_min = np.ones_like(g, dtype=bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            if dx == 0 and dy == 0:
                continue
            is_min &= g <= padded[1 + dx : 1 + dx + side, 1 + dy : 1 + dy + side]
    flat = np.flatnonzero(is_min.ravel())
    return np.asarray(flat[np.argsort(cost[flat])], dtype=np.intp)


def _mirror(positions: FloatArray, node: int, other: IntArray) -> FloatArray | None:
    """``node`` reflected across the line through its two nearest distinct neighbours."""
    nb = np.unique(other)
    if nb.shape[0] < 2:
        return None
    dist = np.hypot(*(positions[nb] - positions[node]).T)
    a, b = positions[nb[np.argsort(dist)[:2]]]
    u = b - a
    length = float(np.hypot(*u))
    if length <= 0.0:
        return None
    u = u / length
    q = positions[node] - a
    return np.asarray(a + 2.0 * (q @ u) * u - q, dtype=np.float64)


def candidates(p: solver.Problem, result: solver.BatchResult, node: int) -> list[FloatArray]:
    """Places worth a full solve for ``node``: its own cost's other lows, then its mirror image."""
    sel, other = _node_links(p, node)
    if sel.shape[0] == 0:
        return []
    pos = result.positions
    here = pos[node]
    grid, side = _grid(pos)
    cost = node_costs(p, result, node, grid)
    now = float(node_costs(p, result, node, here[None, :])[0])
    spacing = float(np.hypot(*(grid[side + 1] - grid[0])))
    out: list[FloatArray] = []
    for k in _local_minima(cost, side):
        if len(out) >= CANDIDATES - 1:
            break
        place = grid[k]
        if float(np.hypot(*(place - here))) < 2.0 * spacing or cost[k] > now + SLACK:
            continue
        if any(float(np.hypot(*(place - q))) < 2.0 * spacing for q in out):
            continue
        out.append(place)
    flipped = _mirror(pos, node, other)
    if (
        flipped is not None
        and float(np.hypot(*(flipped - here))) >= 2.0 * spacing
        and float(node_costs(p, result, node, flipped[None, :])[0]) <= now + SLACK
    ):
        out.append(flipped)
    return out


def relocate(
    p: solver.Problem,
    result: solver.BatchResult,
    *,
    active: IntArray,
    max_iterations: int = 200,
    max_solves: int = MAX_SOLVES,
    seen: list[FloatArray] | None = None,
) -> SearchOutcome:
    """Single-node moves from ``result``: each kept move is a full re-solve at a lower cost.

    Anchored nodes are not moved (their priors hold them). Networks of more than
    ``SEARCH_LIMIT`` active nodes are returned as they are. ``seen``, when given, gets the
    positions of every finite full solve, kept or not (the other lows, for ``batch.mixture``).
    """
    if not 3 <= active.shape[0] <= SEARCH_LIMIT or p.domain != "rss" or not math.isfinite(result.cost):
        return SearchOutcome(result, 0, 0)
    fixed = set() if p.anchor_idx is None else {int(k) for k in p.anchor_idx}
    best = result
    kept = solves = 0
    for _ in range(MAX_PASSES):
        improved = False
        for node in (int(k) for k in active):
            if node in fixed:
                continue
            for place in candidates(p, best, node):
                if solves >= max_solves:
                    return SearchOutcome(best, kept, solves)
                x0 = best.positions.copy()
                x0[node] = place
                solves += 1
                trial = solver.levenberg_marquardt(
                    p, x0, max_iterations=max_iterations, state=solver.result_state(p, best, x0)
                )
                if seen is not None and math.isfinite(trial.cost):
                    seen.append(trial.positions)
                if math.isfinite(trial.cost) and trial.cost < best.cost - MIN_GAIN * max(best.cost, 1.0):
                    best = trial
                    kept += 1
                    improved = True
                    break
        if not improved:
            break
    return SearchOutcome(best, kept, solves)
