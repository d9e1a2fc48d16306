"""The layout's size, corrected for the likelihood's own bias (a parametric bootstrap of the scale).

``LocateOptions(debias="scale")``; off by default (what it gains and loses: docs/benchmarks.md,
"Why snapd is behind GTSAM with anchors").

At high shadowing (sigma_dB / n_p above 1) the maximum-likelihood layout of a small network is
spread too wide: a link fitted too short costs more than one fitted as much too long in dB (the
log-distance model's curvature), so the fit's errors lean outwards. The size error is a large
share of the error where it shows: Patwari's office with its four anchors, 2.36 m absolute RMSE,
1.44 m after the best similarity map of the 40 others (their layout 10 % too wide; GTSAM's 1.70 m
after the map); lab-2g4's ten sensors, 8-23 % too wide on average over seeds (docs/benchmarks.md,
"Why snapd is behind GTSAM with anchors").

The correction measures the bias where the fit can: ``REPLICATES`` data sets drawn from the fitted
model itself (its prediction at the answer plus Gaussian noise of each link's fitted std, seeded),
each solved from the answer with the same problem; the mean similarity scale of the replicates'
layouts onto the answer's (``similarity_scale``: below 1 when the replicates come out wider) is the
factor the answer is shrunk by, about the centroid of the nodes it moves (the active nodes; with
anchors, the others: the anchors keep their known places).

The correction only shrinks. The likelihood's own bias is a spread (every replicate set measured
on real data and the simulations where the model holds, docs/benchmarks.md); a replicate scale
above 1 came only from fits that already broke the model (walls: a layout stretched 2-6 x whose
replicates come back smaller), and enlarging those made them worse (anchor-free walls 19.75 ->
22.44 m mean). Problems outside the model it draws from are left alone: the range domain, the
excess-loss mixture (its noise is not Gaussian), fewer than 3 nodes to move, and above
``LIMIT`` active nodes (the replicates cost ``REPLICATES`` solves, and the bias shrinks with the
network: 0-3 % at 30-44 sensors).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.model import FloatArray, IntArray, predict_rssi

REPLICATES = 16
LIMIT = 100


@dataclass(frozen=True, slots=True)
class Correction:
    """The solve with its layout's size corrected, and the factor applied (1.0: left alone)."""

    result: solver.BatchResult
    factor: float
    replicate_scale: float | None  # the replicates' mean scale (None: not measured)


def similarity_scale(estimate: FloatArray, reference: FloatArray) -> float:
    """The scale of the best similarity map (rotation, reflection, shift, scale) of ``estimate``
    onto ``reference`` (both (k, 2)): below 1 when ``estimate`` is the wider layout."""
    a = estimate - estimate.mean(axis=0)
    b = reference - reference.mean(axis=0)
    norm = float(np.sum(a * a))
    if norm <= 0.0:
        return 1.0
    singular = np.linalg.svd(a.T @ b, compute_uv=False)
    return float(singular.sum() / norm)


def replicate_scale(
    problem: solver.Problem,
    result: solver.BatchResult,
    moved: IntArray,
    *,
    seed: int,
    replicates: int = REPLICATES,
    max_iterations: int = 200,
) -> float:
    """Mean ``similarity_scale`` of the ``moved`` nodes' layouts solved from data drawn from the
    fitted model, onto the answer's."""
    offsets = (result.tx_offset, result.rx_offset) if problem.offsets else (None, None)
    predicted = predict_rssi(result.positions, problem.links, problem.channel, *offsets)
    rng = np.random.default_rng(seed)
    state = solver.result_state(problem, result)
    scales = []
    for _ in range(replicates):
        drawn = predicted + rng.normal(0.0, 1.0, predicted.shape) * problem.sigma
        p = replace(problem, links=replace(problem.links, mean=drawn))
        out = solver.levenberg_marquardt(p, result.positions, max_iterations=max_iterations, state=state)
        if np.all(np.isfinite(out.positions)):
            scales.append(similarity_scale(out.positions[moved], result.positions[moved]))
    return float(np.mean(scales)) if scales else 1.0


def applies(problem: solver.Problem, n_moved: int, n_active: int) -> bool:
    """Whether the correction is measured for this problem (see the module's docstring)."""
    return problem.domain == "rss" and problem.excess is None and n_moved >= 3 and n_active <= LIMIT


def correct(
    problem: solver.Problem,
    result: solver.BatchResult,
    active: IntArray,
    anchor_idx: IntArray,
    *,
    seed: int,
    max_iterations: int = 200,
) -> Correction:
    """``result`` with the moved nodes' layout shrunk by the replicates' scale when it is below 1."""
    moved = np.setdiff1d(active, anchor_idx).astype(np.intp)
    if not applies(problem, int(moved.shape[0]), int(active.shape[0])):
        return Correction(result, 1.0, None)
    scale = replicate_scale(problem, result, moved, seed=seed, max_iterations=max_iterations)
    factor = min(scale, 1.0)
    if factor >= 1.0:
        return Correction(result, 1.0, scale)
    positions = result.positions.copy()
    centre = positions[moved].mean(axis=0)
    positions[moved] = centre + factor * (positions[moved] - centre)
    v = solver.result_state(problem, result, positions)
    out = solver.result_at(problem, v, iterations=result.iterations, converged=result.converged)
    return Correction(out, factor, scale)
