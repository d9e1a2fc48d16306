"""Residual bootstrap of a small network's solve: how far the linearized covariances fall short.

The covariance from the information at the optimum is exact only to first order. In small
networks the log-distance model is strongly curved over the errors of a position (a 0.7 m error
on a 3 m link), and the estimate's spread is wider than the information says; with a Huber loss
the spread also depends on the residuals' actual distribution. Both show when the solve is
repeated on data drawn around the fit: the fitted prediction plus the fit's own whitened
residuals, resampled with random signs and scaled up by ``sqrt(m / (m - p))`` (a fit's residuals
are smaller than the noise). Each replicate is solved from the estimate with the same problem
and brought into the reported frame by the same rule, except that the reflection stays the
estimate's (a wrong reflection is handled on its own, ``uncertainty.mirror_place``).

The draws are never weaker than the model's noise: when the fit's residuals come out smaller than
the calibration's sigma (mean square below 1 after the ``m / (m - p)`` correction, as about half
of all fits do by chance), they are scaled up to it. The reported covariance assumes at least
that noise (``uncertainty.covariance_scale`` is never below 1), and the curvature the bootstrap
measures grows with the noise: replicates at the fit's lower level would under-measure it.

``inflation`` returns, per node, the factor on the linearized covariance whose chi²_2(0.95)
ellipse holds 95 % of the replicates' own distances (bootstrap calibration of the region, Beran
1987; ``calibrated``): the node's scale from the mean squared Mahalanobis distance of its
replicates from the estimate over its expectation (the covariance's rank), the tail's shape from
the 95 % quantile of every node's distances over its own mean, pooled (one node's 24 replicates
fix a mean but not a 95 % quantile). Where the estimate's spread is Gaussian the shape's factor is
1 and this is the mean's factor; where its tail is heavier than chi²_2 (frame motions and folds
at high noise) the region grows with it. The factor is never below 1. It also returns the mean's
degrees of freedom (replicates times rank): the factor is an estimate, and the report's 95 %
region accounts for it (``uncertainty.region_factor``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.coordinates import RigidMap
from snapd.estimator.model import FloatArray, IntArray
from snapd.estimator.uncertainty import CHI2_2_95

# Networks up to this many active nodes are resampled. Above, the replicates cost several times
# the solve, although the relative frame would still gain (docs/benchmarks.md "Estimator
# accuracy", coverage, and "Measurements behind the estimator's choices").
BOOTSTRAP_LIMIT = 40
REPLICATES = 24
# Iterations per replicate: it starts at the estimate, next to its own optimum, but at high noise
# 10 were too few (10 nodes, sigma/n_p 1.7, absolute frame: coverage 0.872 against 0.894 with 30).
REPLICATE_ITERATIONS = 30


@dataclass(frozen=True, slots=True)
class Inflation:
    """Per node: the factor (>= 1) on its covariance and the degrees of freedom it was estimated
    with (replicates times the covariance's rank; 0 where no replicate measured it); and the
    tail's factor shared by all nodes (``calibrated``; 1: Gaussian, or not measured)."""

    factors: FloatArray
    dof: FloatArray
    tail: float = 1.0


def calibrated(distances: FloatArray, rank: IntArray) -> tuple[FloatArray, float]:
    """Per node the factor on its covariance whose 95 % ellipse holds 95 % of its replicates, and
    the tail's factor (module docstring).

    ``distances`` is (replicates, nodes): each replicate's squared Mahalanobis distance from the
    estimate under the covariance being calibrated; ``rank`` that covariance's rank per node.
    Node ``k``'s scale is ``s_k = mean_r d_rk / rank_k`` (its distances over chi²'s mean); the
    tail's factor ``tau`` is the 95 % quantile of the pooled ``d_rk / s_k`` of the rank-2 nodes
    over ``chi²_2(0.95)`` (1 when chi²_2 holds, whatever each node's scale), and the factor is
    ``max(1, s_k tau)``: node k's ellipse then holds its replicates' 95 % quantile as the pool's
    shape puts it. ``tau`` is 1 with fewer than 20 pooled distances (no 95 % quantile from them).
    """
    R, n = distances.shape
    factors = np.ones(n)
    if R == 0:
        return factors, 1.0
    has = rank > 0
    scale = np.zeros(n)
    scale[has] = distances[:, has].mean(axis=0) / rank[has]
    pool = (rank == 2) & (scale > 0.0)
    tau = 1.0
    if R * int(pool.sum()) >= 20:
        tau = float(np.quantile(distances[:, pool] / scale[pool], 0.95)) / CHI2_2_95
    factors[has] = np.maximum(1.0, scale[has] * tau)
    return factors, tau


def scaled_residuals(residuals: FloatArray, unknowns: int) -> FloatArray | None:
    """The whitened residuals the replicates resample: scaled by ``sqrt(m / (m - p))`` and never
    weaker than the model's noise (module docstring); None without degrees of freedom."""
    m = residuals.shape[0]
    dof = m - unknowns
    if dof <= 0:
        return None
    e = residuals * np.sqrt(m / dof)
    power = float(np.mean(e * e))
    if 0.0 < power < 1.0:
        e = e / np.sqrt(power)
    return np.asarray(e, dtype=np.float64)


def resampled(rng: np.random.Generator, e: FloatArray) -> FloatArray:
    """One replicate's whitened noise: ``e`` drawn with replacement, each with a random sign."""
    m = e.shape[0]
    return np.asarray(rng.choice(e, size=m, replace=True) * rng.choice((-1.0, 1.0), size=m), dtype=np.float64)


def _frame_like(positions: FloatArray, first: int, second: int, reflect: bool) -> RigidMap:
    """``first`` at the origin, ``second`` on +x, mirrored across x when ``reflect``."""
    v = positions[second] - positions[first]
    norm = float(np.hypot(v[0], v[1]))
    ex = v / norm if norm > 0 else np.array([1.0, 0.0])
    R = np.array([[ex[0], ex[1]], [-ex[1], ex[0]]])
    if reflect:
        R = np.diag([1.0, -1.0]) @ R
    return RigidMap(R=R, t=-(R @ positions[first]))


def inflation(
    problem: solver.Problem,
    result: solver.BatchResult,
    covs: FloatArray,
    frame: RigidMap,
    trio: tuple[int, int, int | None] | None,
    active: IntArray,
    *,
    unknowns: int,
    seed: int = 0,
    replicates: int | None = None,
) -> Inflation:
    """Per-node factors >= 1 on each node's covariance ``covs`` (reported frame) from the bootstrap."""
    n = problem.n_nodes
    out = Inflation(factors=np.ones(n), dof=np.zeros(n))
    if problem.domain != "rss":
        return out
    e = scaled_residuals(result.residuals, unknowns)
    if e is None:
        return out
    predicted = problem.links.mean - result.residuals * problem.sigma
    state = solver.result_state(problem, result)
    reported = frame.apply(result.positions)
    reflect = bool(np.linalg.det(frame.R) < 0.0)
    pinv = np.stack([np.linalg.pinv(c, rcond=1e-9, hermitian=True) for c in covs])
    rank = np.array([np.linalg.matrix_rank(c, tol=1e-12 * max(float(np.trace(c)), 1e-300)) for c in covs])
    rng = np.random.default_rng(seed)
    distances: list[FloatArray] = []
    for _ in range(REPLICATES if replicates is None else replicates):
        links = replace(problem.links, mean=predicted + resampled(rng, e) * problem.sigma)
        rep = solver.levenberg_marquardt(
            replace(problem, links=links),
            result.positions,
            max_iterations=REPLICATE_ITERATIONS,
            state=state,
        )
        if not np.all(np.isfinite(rep.positions)):
            continue
        if trio is not None:
            xy = _frame_like(rep.positions, trio[0], trio[1], reflect).apply(rep.positions)
        else:
            xy = frame.apply(rep.positions)
        d = xy - reported
        distances.append(np.einsum("ni,nij,nj->n", d, pinv, d))
    if not distances:
        return out
    in_active = np.zeros(n, dtype=bool)
    in_active[active] = True
    ranked = np.where(in_active, rank, 0)
    calibration, tail = calibrated(np.stack(distances), ranked)
    factors, dofs = np.ones(n), np.zeros(n)
    factors[active] = calibration[active]
    dofs[active] = len(distances) * rank[active]
    return Inflation(factors=factors, dof=dofs, tail=tail)
