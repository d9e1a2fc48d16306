"""Which per-node offsets the data support (ESTIMATION.md: the paper's biased sensor 5).

Estimating an offset for every node costs efficiency when the sensors are not biased: each offset
trades against the node's distances. ``solve`` keeps the offsets only when a likelihood-ratio
test says they explain the data (``identifiable`` counts them); ``significant`` tells which
single offsets stand out (a per-node test, used for reporting and by callers who want a sparse
set).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from snapd.estimator.batch import BatchResult, Problem
from snapd.estimator.model import FloatArray

# An offset is kept when it is this many standard deviations from zero and at least MIN_DB.
SIGNIFICANT_Z = 3.0
SIGNIFICANT_MIN_DB = 1.0
# Marginal standard deviations from a dense inverse up to this many unknowns, else conditional.
DENSE_LIMIT = 3000


def offset_covariance(problem: Problem, result: BatchResult) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Variances of t_i, of r_i and their covariance, (n,) each, at the solution.

    Marginal (positions integrated out) for small problems: the inverse of the information with a
    tiny ridge for the anchor-free gauge, which moves positions only. Above DENSE_LIMIT unknowns the
    conditional variances (positions held), which are smaller: more offsets pass the test there.
    """
    n = problem.n_nodes
    F = sp.csr_matrix(result.information)
    size = F.shape[0]
    if size <= DENSE_LIMIT:
        Fd = F.toarray()
        ridge = 1e-9 * max(float(np.diag(Fd).mean()), 1e-12)
        C = np.linalg.inv(Fd + ridge * np.eye(size))
        idx = np.arange(n)
        return C[2 * n + idx, 2 * n + idx], C[3 * n + idx, 3 * n + idx], C[2 * n + idx, 3 * n + idx]
    diag = F.diagonal()
    return 1.0 / diag[2 * n : 3 * n], 1.0 / diag[3 * n :], np.zeros(n)


def significant(problem: Problem, result: BatchResult) -> npt.NDArray[np.bool_]:
    """(2n,) mask over ``[t, r]`` of the offsets worth estimating.

    Where the data only see ``t_i + r_i`` (both directions combined), the sum is tested and both
    are kept together; with separate directions t_i and r_i are tested on their own.
    """
    vt, vr, ctr = offset_covariance(problem, result)
    t, r = result.tx_offset, result.rx_offset

    def test(value: FloatArray, var: FloatArray) -> npt.NDArray[np.bool_]:
        z = np.abs(value) / np.sqrt(np.maximum(var, 1e-300))
        return np.asarray((z > SIGNIFICANT_Z) & (np.abs(value) >= SIGNIFICANT_MIN_DB), dtype=np.bool_)

    if bool(problem.links.symmetric.all()):
        keep = test(t + r, vt + vr + 2.0 * ctr)
        return np.concatenate([keep, keep])
    return np.concatenate([test(t, vt), test(r, vr)])


def identifiable(problem: Problem) -> int:
    """Number of offset unknowns the data can see: n if only ``t_i + r_i`` is visible, else 2n - 1."""
    n = problem.n_nodes
    return n if bool(problem.links.symmetric.all()) else max(2 * n - 1, 1)
