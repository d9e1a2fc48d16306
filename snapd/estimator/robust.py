"""Huber's loss on whitened residuals (Huber 1981): its cost and its IRLS weights.

The batch solve, the recursive estimator's relinearization and the calibration fit all weigh
their residuals with it.
"""

from __future__ import annotations

import numpy as np

from snapd.estimator.model import FloatArray

# Huber's threshold on whitened residuals (95 % efficiency at the normal distribution): the batch
# solve's, the recursive estimator's and the calibration fit's default.
HUBER_K = 1.345


def huber_cost(e: FloatArray, k: float | None) -> float:
    """``sum rho(e)``: e²/2 inside ±k, k|e| - k²/2 outside (plain least squares with k None)."""
    if k is None:
        return float(0.5 * (e * e).sum())
    a = np.abs(e)
    return float(np.where(a <= k, 0.5 * e * e, k * a - 0.5 * k * k).sum())


def huber_weights(e: FloatArray, k: float | None) -> FloatArray:
    """IRLS weights of the Huber loss: 1 inside ±k, k/|e| outside."""
    if k is None:
        return np.ones_like(e)
    a = np.abs(e)
    return np.asarray(np.where(a <= k, 1.0, k / np.maximum(a, 1e-300)), dtype=np.float64)
