"""Array helpers for the estimator's hot paths."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import numpy.typing as npt

ScalarT = TypeVar("ScalarT", bound=np.generic)


def unique_ints(values: npt.NDArray[ScalarT]) -> npt.NDArray[ScalarT]:
    """The sorted distinct values of an integer array: ``np.unique(values)``, by a sort.

    numpy 2.4's ``np.unique`` without ``return_*`` options takes a hash-table path that is 10 to 50
    times slower than sorting on large integer arrays (1.6 M keys: 1.7 s against 0.05 s, measured;
    the sparse pattern of N = 10,000's normal equations, the sensor ids of 285,000 samples).
    """
    a = np.sort(values.ravel())
    if a.shape[0] == 0:
        return a
    keep = np.empty(a.shape[0], dtype=bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    out: npt.NDArray[ScalarT] = a[keep]
    return out
