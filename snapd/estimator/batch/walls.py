"""The excess-loss stage of the batch pipeline (``snapd.estimator.excess``): walls that only take power.

After the multi-start solve under Huber's loss, the mixture of line-of-sight and blocked links is
fitted to its residuals. When the likelihood-ratio test keeps it ("auto"; always with "on"), the
problem is solved again under the mixture, from the Huber solution, from every start layout and
from the ranges solution (whose range residual is bounded when a blocked link overstates its
distance, so it does not fold where the log-domain fit does), and the lowest mixture cost wins;
the mixture's weight and scale are then re-estimated at that solution and the solve repeated until
they settle. All candidates are compared under one model: the mixture of the round.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from snapd.estimator import excess
from snapd.estimator.batch import solver
from snapd.estimator.model import FloatArray

# Re-estimation rounds of the mixture's weight and scale, and when they count as settled.
ROUNDS = 4
WEIGHT_TOLERANCE = 0.01
SCALE_TOLERANCE = 0.05


def fit(
    problem: solver.Problem,
    result: solver.BatchResult,
    layouts: Sequence[FloatArray],
    *,
    mode: str,
    sign: float,
    max_iterations: int,
) -> tuple[solver.Problem, solver.BatchResult, excess.Estimate | None]:
    """The problem and solve under the excess-loss mixture, or the Huber ones unchanged (and the
    mixture's estimate at the Huber solve, None with mode "off")."""
    if mode == "off" or problem.domain != "rss":
        return problem, result, None
    if mode == "auto" and problem.n_nodes > excess.AUTO_LIMIT:
        return problem, result, None
    first = excess.estimate(result.residuals, problem.huber_k, sign)
    if first.loss.weight <= 0.0 or (mode == "auto" and not first.significant):
        return problem, result, first
    est = first
    candidates = [*layouts, _ranges_layout(problem, layouts)]
    p = replace(problem, excess=est.loss)
    best = solver.levenberg_marquardt(
        p, result.positions, max_iterations=max_iterations, state=solver.result_state(p, result)
    )
    best = solver.lowest_cost(p, best, candidates, max_iterations=max_iterations)
    for _ in range(ROUNDS):
        again = excess.estimate(best.residuals, problem.huber_k, sign)
        if again.loss.weight <= 0.0:
            break
        settled = (
            abs(again.loss.weight - est.loss.weight) < WEIGHT_TOLERANCE
            and abs(math.log(again.loss.scale / est.loss.scale)) < SCALE_TOLERANCE
        )
        est = again
        p = replace(problem, excess=est.loss)
        best = solver.levenberg_marquardt(
            p, best.positions, max_iterations=max_iterations, state=solver.result_state(p, best)
        )
        if settled:
            break
    return p, best, est


def _ranges_layout(problem: solver.Problem, layouts: Sequence[FloatArray]) -> FloatArray:
    """The ranges solver's layout (std proportional to the measured range, Huber), from the first
    start: an extra start for the mixture."""
    rs = solver.range_sigma(problem.links, problem.channel, problem.sigma, proportional=True)
    ranged = replace(problem, domain="range", range_sigma=rs, offsets=False, excess=None)
    x0 = layouts[0] if layouts else np.zeros((problem.n_nodes, 2))
    return solver.levenberg_marquardt(ranged, x0, max_iterations=200).positions
