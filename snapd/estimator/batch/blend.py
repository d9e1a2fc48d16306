"""The RSS-domain solve beside the range-domain solve (``blend = "auto"``): their midpoint with
anchors, and the range solve alone anchor-free when the RSS fit's residuals are far wider than the
calibration says.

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
The reported covariance adds the two solves' spread about their mean (``between``) to the ml
information's: without it the regions of a 30-sensor model-holding network held 0.850 of the
true positions at sigma/n_p 1.7 (0.898 for the ml solve alone).
Anchor-free, the two layouts' sizes are not tied down by anything, and the range domain can
shrink a whole network (the 28-node ring of utah-rti28: 0.58 of the RSS solve's size, 2.96 m
against 1.47 m), so there the midpoint is not taken. But where the RSS fit's residuals are
significantly wider than the calibration's std (``misfit``: their robust scale in units of that
std, net of the unknowns fitted, above 1 by more than ``MISFIT_Z`` of its standard errors), the
channel departs
from the model in a way the fit did not absorb, and that is what walls do: every link across a
wall loses power, and the RSS fit folds the layout to explain the losses by distance (the
suite's walled simulations: 20.8 / 28.7 / 9.8 m, robust scale 1.44 / 1.27 / 1.96). The range
solve, whose blocked links pull with a bounded force, is then reported alone (7.6 / 10.2 /
6.0 m). No simulation without walls, real data set or lab-2g4 network measured comes near the
test (docs/benchmarks.md, "Issue 12 item 4: the midpoint of two solves with anchors").
"""

from __future__ import annotations

import numpy as np

from snapd.estimator.batch import solver
from snapd.estimator.model import FloatArray, IntArray

# The robust scale of the whitened residuals (``residual_scale``) must exceed 1 by this many of
# its standard errors for ``misfit``: a one-sided test at 0.1 %.
MISFIT_Z = 3.09
# The normal distribution's MAD over its std, and the standard error of the MAD's estimate of the
# std in units of std / sqrt(m) (its asymptotic efficiency at the normal is 37 %).
MAD_TO_STD = 1.4826
MAD_SE = 1.1664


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


def shift_m(offset: FloatArray, moved: IntArray) -> float:
    """RMS length (m) of the ``moved`` nodes' moves ``offset`` ((n, 2)) to the midpoint: half the
    two solves' RMS difference."""
    if moved.shape[0] == 0:
        return 0.0
    d = offset[moved]
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def between(offset: FloatArray) -> FloatArray:
    """Each node's ``delta delta'`` ((n, 2, 2)) for its move ``delta`` to the midpoint: the spread
    of the two solves about their mean, which the midpoint's covariance adds to the one the
    information gives (the total variance of a model average: within plus between, Buckland et al.
    1997). Where the two solves agree it adds nothing; where they disagree, the reported region
    holds both."""
    return np.asarray(offset[:, :, None] * offset[:, None, :], dtype=np.float64)


def residual_scale(residuals: FloatArray, unknowns: int) -> float:
    """The whitened residuals' robust std: ``1.4826 MAD``, times ``sqrt(m / (m - p))`` for the
    ``unknowns`` the fit absorbed (1 when the model's std is right)."""
    m = residuals.shape[0]
    if m <= unknowns or m == 0:
        return float("nan")
    mad = float(np.median(np.abs(residuals - np.median(residuals))))
    return MAD_TO_STD * mad * float(np.sqrt(m / (m - unknowns)))


def misfit(residuals: FloatArray, unknowns: int) -> bool:
    """Whether the residuals are significantly wider than the model's std (``residual_scale``
    above 1 by ``MISFIT_Z`` standard errors). Never with fewer residual degrees of freedom than
    unknowns: the fit then absorbs most of the channel, and the MAD's standard error is far from
    its asymptotic one (the paper's five sensors, 10 links for 7 unknowns)."""
    if residuals.shape[0] - unknowns < unknowns:
        return False
    scale = residual_scale(residuals, unknowns)
    if not np.isfinite(scale):
        return False
    se = MAD_SE / float(np.sqrt(residuals.shape[0]))
    return bool((scale - 1.0) / se > MISFIT_Z)
