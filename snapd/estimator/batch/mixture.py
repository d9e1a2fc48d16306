"""The posterior mean over near-equal optima: the distinct lows the solve found, each weighted by
its Laplace-approximated posterior mass, averaged after aligning them to the best one.

Maximum likelihood keeps one low. When two lows carry similar posterior mass (a small network at
a high sigma / n_p: the layout and a fold of it at nearly the same cost), the estimate with the
least expected squared error is the posterior mean, which sits between them. Each optimum ``k``
gets the weight ``w_k ∝ exp(-cost_k) det(H_k)^(-1/2)``: ``cost`` is the solve's negative
log-likelihood (``sum rho(e)`` of whitened residuals plus the priors') and ``H_k`` its
Gauss-Newton information with the loss's weights, the gauge (anchor-free: translation and rotation)
projected out the same way at every optimum. Anchor-free, each optimum is first mapped onto the
best by the best rigid map, reflection allowed, so that a mirror image of the layout is the same
optimum and not averaged into a collapse; anchored, the anchors fix the frame and no map is made.
When one low holds more than ``DOMINANT`` of the mass, the best solve is returned as it is.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from snapd.estimator.batch import solver
from snapd.estimator.coordinates import procrustes
from snapd.estimator.model import FloatArray, IntArray

# One low holding more than this share of the mass is the answer alone (today's answer, exactly).
DOMINANT = 0.99
# Optima whose cost exceeds the best's by more than this (negative-log-likelihood units) carry
# a weight below exp(-15) before their curvature's factor: left out without being solved.
COST_WINDOW = 15.0
# Two optima are one when, aligned, no active node differs by more than this share of the
# layout's extent.
SAME_SHARE = 0.01
# The dense information of networks up to this many active nodes (the mixture's limit).
NODE_LIMIT = 200


@dataclass(frozen=True, slots=True)
class Mixture:
    """The optima averaged: their positions aligned onto the best (k, n, 2), costs and weights,
    the best first."""

    positions: FloatArray
    costs: FloatArray
    weights: FloatArray

    def spread(self) -> FloatArray:
        """(n, 2, 2) the weighted covariance of each node's place between the optima."""
        mean = np.einsum("k,kni->ni", self.weights, self.positions)
        d = self.positions - mean[None]
        return np.asarray(np.einsum("k,kni,knj->nij", self.weights, d, d), dtype=np.float64)

    def info(self) -> dict[str, object]:
        """For the positions JSON: how many optima were averaged, their costs and weights."""
        return {
            "count": int(self.weights.shape[0]),
            "costs": [float(c) for c in self.costs],
            "weights": [float(w) for w in self.weights],
        }


@dataclass(frozen=True, slots=True)
class Outcome:
    """The result to report (the weighted mean's, or the best solve itself) and the mixture that
    made it (None: one low dominates, or there was nothing to average)."""

    result: solver.BatchResult
    mixture: Mixture | None


def log_volume(p: solver.Problem, result: solver.BatchResult, active: IntArray) -> float:
    """``log det H`` at an optimum: the loss-weighted Gauss-Newton information on the active
    nodes' coordinates (and the offsets), the rigid gauge projected out when there are no anchors.
    ``inf`` when what is left is singular (a direction the data do not fix)."""
    H = solver.weighted_information(p, solver.result_state(p, result)).toarray()
    n = p.n_nodes
    coords = np.stack([2 * active, 2 * active + 1], axis=1).reshape(-1)
    keep = np.concatenate([coords, np.arange(2 * n, p.n_state)])
    H = H[np.ix_(keep, keep)]
    if p.anchor_idx is None or p.anchor_idx.shape[0] == 0:
        xy = result.positions[active] - result.positions[active].mean(axis=0)
        k = active.shape[0]
        gauge = np.zeros((keep.shape[0], 3))
        gauge[0 : 2 * k : 2, 0] = 1.0
        gauge[1 : 2 * k : 2, 1] = 1.0
        gauge[0 : 2 * k : 2, 2] = -xy[:, 1]
        gauge[1 : 2 * k : 2, 2] = xy[:, 0]
        Q = scipy.linalg.null_space(gauge.T)
        H = Q.T @ H @ Q
    sign, logdet = np.linalg.slogdet(H)
    return float(logdet) if sign > 0 and math.isfinite(logdet) else math.inf


def _aligned(reference: FloatArray, xy: FloatArray, active: IntArray, anchored: bool) -> FloatArray:
    """``xy`` mapped onto ``reference`` (anchor-free: the best rigid map on the active nodes,
    reflection allowed; anchored: as it is)."""
    if anchored:
        return xy
    return procrustes(xy[active], reference[active]).apply(xy)


def weights(costs: FloatArray, log_volumes: FloatArray) -> FloatArray:
    """Laplace's posterior mass of each optimum, normalized: ``exp(-cost) det(H)^(-1/2)``."""
    log_mass = -costs - 0.5 * log_volumes
    log_mass = log_mass - log_mass.max()
    mass = np.exp(log_mass)
    return np.asarray(mass / mass.sum(), dtype=np.float64)


def combine(
    p: solver.Problem,
    best: solver.BatchResult,
    candidates: Sequence[FloatArray],
    *,
    active: IntArray,
    max_iterations: int = 200,
) -> Outcome:
    """The weighted mean of ``best`` and the distinct optima of ``p`` reached from
    ``candidates`` (layouts: each solved from there with ``best``'s offsets, kept when its cost is
    within ``COST_WINDOW`` of the best's and it is not one already kept)."""
    if not 3 <= active.shape[0] <= NODE_LIMIT or not math.isfinite(best.cost) or not candidates:
        return Outcome(best, None)
    anchored = p.anchor_idx is not None and p.anchor_idx.shape[0] > 0
    extent = float(np.ptp(best.positions[active], axis=0).max())
    tol = SAME_SHARE * max(extent, 1.0)
    optima: list[tuple[solver.BatchResult, FloatArray]] = [(best, best.positions)]

    def among(xy: FloatArray, layouts: Iterable[FloatArray]) -> bool:
        return any(float(np.abs(xy[active] - q[active]).max()) < tol for q in layouts)

    def known(xy: FloatArray) -> bool:
        return among(xy, (q for _, q in optima))

    starts: list[FloatArray] = []
    for x0 in candidates:
        xy = _aligned(best.positions, x0, active, anchored)
        if known(xy) or among(xy, starts):
            continue
        starts.append(xy)
    for x0 in starts:
        out = solver.levenberg_marquardt(
            p, x0, max_iterations=max_iterations, state=solver.result_state(p, best, x0)
        )
        if not math.isfinite(out.cost) or out.cost > best.cost + COST_WINDOW:
            continue
        xy = _aligned(best.positions, out.positions, active, anchored)
        if known(xy):
            continue
        optima.append((out, xy))
    if len(optima) == 1:
        return Outcome(best, None)
    costs = np.array([r.cost for r, _ in optima])
    volumes = np.array([log_volume(p, r, active) for r, _ in optima])
    if not math.isfinite(volumes[0]):
        return Outcome(best, None)
    w = weights(costs, volumes)
    stack = np.stack([xy for _, xy in optima])
    top = int(np.argmax(w))
    if w[top] > DOMINANT:
        # One low: itself (the best solve unless a re-solve under the final model went lower).
        return Outcome(optima[top][0], None if top == 0 else Mixture(stack, costs, w))
    mean_xy = np.einsum("k,kni->ni", w, stack)
    v = solver.result_state(p, best, mean_xy)
    if p.offsets:
        n = p.n_nodes
        v[2 * n : 3 * n] = np.einsum("k,kn->n", w, np.stack([r.tx_offset for r, _ in optima]))
        v[3 * n :] = np.einsum("k,kn->n", w, np.stack([r.rx_offset for r, _ in optima]))
    mean = solver.result_at(p, v, iterations=best.iterations, converged=best.converged)
    return Outcome(mean, Mixture(stack, costs, w))
