"""With anchors, the midpoint of the RSS-domain solve and the range-domain solve (``blend = "auto"``).

The two solvers lean opposite ways where the channel departs from the model (docs/benchmarks.md,
"Issue 12 item 4: the midpoint of two solves with anchors"). The RSS-domain maximum likelihood
(solver "ml") spreads the layout too wide: a link fitted too short costs more than one fitted as
much too long in dB (the log-distance model's curvature), and where the office's short links
shadow more than its long ones the fit leans outwards further (Patwari's office with its four
anchors: the 40 others' layout 9 % too wide, 2.36 m absolute RMSE). Range factors with a std
proportional to the *measured* range (solver "ranges", what GTSAM uses) lean inwards: a link
measured too long gets a wider std, so the strong short links dominate, and a blocked link's
residual is bounded (a redescending influence for links weaker than predicted: walls). With at
least three anchors both estimates are in the anchors' frame, whose scale and pose the anchors
fix, so their errors are mostly these opposite leans, and the midpoint cancels a share of both.

No weight is chosen: each solve is the one its solver gives alone (the ranges solve from its own
multi-start), and the blend is their mean, node by node; the anchors stay where both put them.
Anchor-free, the two layouts' sizes are not tied down by anything, and the range domain can
shrink a whole network (the 28-node ring of utah-rti28: 0.58 of the RSS solve's size, 2.96 m
against 1.47 m), so there the RSS solve is kept alone.
"""

from __future__ import annotations

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.model import FloatArray, IntArray


def midpoint(
    problem: solver.Problem, result: solver.BatchResult, other: FloatArray, moved: IntArray
) -> solver.BatchResult:
    """``result`` with each of the ``moved`` nodes at the mean of its place there and in ``other``
    ((n, 2) positions in the same frame); offsets and the rest as in ``result``, and the cost,
    residuals and information of ``problem`` at that state."""
    positions = result.positions.copy()
    positions[moved] = 0.5 * (positions[moved] + other[moved])
    v = solver.result_state(problem, result, positions)
    return solver.result_at(problem, v, iterations=result.iterations, converged=result.converged)


def shift_m(result: solver.BatchResult, blended: solver.BatchResult, moved: IntArray) -> float:
    """RMS distance (m) the ``moved`` nodes went from ``result`` to ``blended``: half the two
    solves' RMS difference."""
    if moved.shape[0] == 0:
        return 0.0
    d = blended.positions[moved] - result.positions[moved]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
