"""The estimator's array helpers equal the numpy calls they stand in for."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.estimator.arrays import unique_ints


@pytest.mark.parametrize("size", [0, 1, 2, 1000])
def test_unique_ints_equals_numpys_unique(size: int) -> None:
    rng = np.random.default_rng(size)
    for dtype in (np.int64, np.intp, np.int32):
        values = rng.integers(-50, 50, size).astype(dtype)
        got, want = unique_ints(values), np.unique(values)
        assert got.dtype == want.dtype
        np.testing.assert_array_equal(got, want)
    grid = rng.integers(0, 7, (size, 3))
    np.testing.assert_array_equal(unique_ints(grid), np.unique(grid))  # flattened, as np.unique
