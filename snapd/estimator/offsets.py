"""Per-node transmit / receive offsets (the paper's biased sensor 5): one policy for the batch solve
and the recursive estimator.

Eq. 1 with offsets reads ``s = c + t_i + r_j + a log10 d`` (``model``). Estimating an offset for
every node costs efficiency when the sensors are not biased: each offset trades against the node's
distances. So, in both estimators:

- the prior on each offset is zero-mean, Huber beyond ``OFFSET_HUBER_K`` of its std (a few sensors
  strongly biased, most not);
- "auto" tries offsets only where they can be told from geometry (``testable``);
- they are kept when a likelihood-ratio test says they explain the data (``significant``), over
  the offsets the data can see (``identifiable``);
- in the batch solve, where the pairs' two directions measure the sensors' spread of offsets
  (``measured_sigma``) and it is the smaller one, the offsets the positions' fit finds under that
  spread as their prior must be consistent with it (``consistent``): a veto on offsets that absorb
  walls or a fold; those that pass are solved and tested again under the option's prior (a gain
  moving ``t_i`` and ``r_i`` alike is not in that spread).

Costs are in one convention everywhere: ``sum rho(e)`` over whitened residuals plus the priors'
``rho`` (half the chi-square for least squares), so twice a cost difference is the test statistic.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import chdtri

from snapd.estimator.model import FloatArray

# The prior on each of t_i and r_i: zero-mean, this std (``LocateOptions.offset_sigma_db`` and
# ``RecursiveOptions.offset_sigma_db``), Huber beyond OFFSET_HUBER_K of it.
OFFSET_SIGMA_DB = 4.0
OFFSET_HUBER_K = 0.5
# "auto" tries offsets up to this many nodes: beyond, the test's two more solves with n or 2n more
# unknowns cost too much for a default (ask for offsets with "on").
AUTO_LIMIT = 1000
# The likelihood-ratio test's level: offsets stay when the 99 % quantile is exceeded.
TEST_LEVEL = 0.01


def identifiable(n_nodes: int, symmetric: bool) -> int:
    """Number of offset unknowns the data can see: n if only ``t_i + r_i`` is visible (every link
    symmetric, both directions combined), else 2n - 1 (a common offset is the calibration's c)."""
    return n_nodes if symmetric else max(2 * n_nodes - 1, 1)


def testable(degrees: Sequence[int], pairs: int) -> bool:
    """Offsets can be told from geometry: every node has at least three neighbours and there are
    more linked pairs than position and offset unknowns together (about 3n), so offsets cannot absorb
    the geometry; and at most ``AUTO_LIMIT`` nodes."""
    n = len(degrees)
    return 0 < n <= AUTO_LIMIT and min(degrees) >= 3 and pairs >= 3 * n


def significant(cost_with: float, cost_without: float, k: int) -> bool:
    """The likelihood-ratio test: twice the cost the offsets save exceeds the chi-square quantile
    with ``k`` degrees of freedom at ``TEST_LEVEL`` (costs in this module's convention)."""
    # chdtri(k, p) is the (1 - p) chi-square quantile (scipy.stats costs 0.4 s to import).
    return 2.0 * (cost_without - cost_with) > float(chdtri(k, TEST_LEVEL))


def measured_sigma(asymmetry: FloatArray, std: FloatArray) -> float | None:
    """The std of each of ``t_i`` and ``r_i`` that the two directions of the pairs measure, or None
    when they do not measure it.

    ``asymmetry`` is ``t_i - r_i`` from each pair's two directions alone (``trust.asymmetry``: no
    layout, no wall, no shadowing the directions share enters it; nan where unmeasured), ``std``
    its std. With transmit and receive offsets drawn alike and independently (a radio's output
    power and its receiver's gain), ``t_i - r_i`` has twice the variance of each, and so has
    ``t_i + r_i``, the part the positions see: the spread the geometry-free half of the data shows
    is the spread the offsets may have. Robust (the median absolute deviation: a few biased sensors,
    most not), net of the estimates' own noise. None unless the differences show offsets at all
    (chi-square of ``asymmetry / std`` beyond the ``TEST_LEVEL`` quantile) and their spread is
    resolved (above the median std of an estimate): one hot sensor among clean ones, or radios
    whose two sides move together, leave the prior as it was.
    """
    ok = np.isfinite(asymmetry) & np.isfinite(std) & (std > 0.0)
    if int(ok.sum()) < 3:
        return None
    u, s = asymmetry[ok], std[ok]
    if float(np.sum((u / s) ** 2)) <= float(chdtri(u.shape[0] - 1, TEST_LEVEL)):
        return None
    mad = 1.4826 * float(np.median(np.abs(u - np.median(u))))
    noise2 = float(np.median(s**2))
    spread2 = mad * mad - noise2
    if spread2 <= noise2:
        return None
    return float(np.sqrt(spread2 / 2.0))


def consistent(total: FloatArray, sigma: float) -> bool:
    """The fitted ``t_i + r_i`` (``total``, what the positions see) hold the spread that the
    directions measured (``measured_sigma``: ``sigma`` for each side, ``2 sigma²`` for the sum).

    Fitted offsets are shrunk towards their prior, so their spread is at most the prior's when
    the offsets are the radios'; a bulk of them far wider is something else the offsets absorbed
    (walls or a fold of the layout, which bias both directions of a pair alike). Robust, as the
    prior (a few biased sensors, most not): ``n MAD² / (2 sigma²)`` against the chi-square
    quantile with n degrees of freedom at ``TEST_LEVEL``."""
    n = int(total.shape[0])
    if n < 3 or not sigma > 0.0:
        return True
    mad = 1.4826 * float(np.median(np.abs(total - np.median(total))))
    return n * mad * mad / (2.0 * sigma * sigma) <= float(chdtri(n, TEST_LEVEL))
