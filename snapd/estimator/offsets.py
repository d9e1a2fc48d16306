"""Which per-node offsets the data support (docs/estimation.md: the paper's biased sensor 5).

Estimating an offset for every node costs efficiency when the sensors are not biased: each offset
trades against the node's distances. ``solve`` keeps the offsets only when a likelihood-ratio
test says they explain the data; ``identifiable`` counts the offsets the test is over.
"""

from __future__ import annotations

from snapd.estimator.batch.solver import Problem


def identifiable(problem: Problem) -> int:
    """Number of offset unknowns the data can see: n if only ``t_i + r_i`` is visible, else 2n - 1."""
    n = problem.n_nodes
    return n if bool(problem.links.symmetric.all()) else max(2 * n - 1, 1)
