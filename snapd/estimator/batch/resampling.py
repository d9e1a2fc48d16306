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

``inflation`` returns, per node, the mean squared Mahalanobis distance of the replicates from
the estimate under the linearized covariance, divided by its expectation (the covariance's
rank); the report multiplies the covariance by it where it exceeds 1. It also returns that
mean's degrees of freedom (replicates times rank): the factor is an estimate, and the report's
95 % region accounts for it (``uncertainty.region_factor``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.coordinates import RigidMap
from snapd.estimator.model import FloatArray, IntArray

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
    with (replicates times the covariance's rank; 0 where no replicate measured it)."""

    factors: FloatArray
    dof: FloatArray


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
    total = np.zeros(n)
    done = 0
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
        total += np.einsum("ni,nij,nj->n", d, pinv, d)
        done += 1
    if done == 0:
        return out
    has = rank > 0
    ratio = np.ones(n)
    ratio[has] = total[has] / done / rank[has]
    factors, dofs = np.ones(n), np.zeros(n)
    factors[active] = np.maximum(1.0, ratio[active])
    dofs[active] = done * rank[active]
    return Inflation(factors=factors, dof=dofs)
