"""Accuracy after the best rigid alignment (rotation, translation, reflection), as docs/estimation.md scores it."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np


def aligned_errors(
    estimate: Mapping[int, tuple[float, float]], truth: Mapping[int, tuple[float, float]]
) -> dict[int, float]:
    """Each common sensor's distance from the truth after the best rigid fit of the estimate."""
    ids = sorted(set(estimate) & set(truth))
    est = np.array([estimate[i] for i in ids], dtype=float)
    tru = np.array([truth[i] for i in ids], dtype=float)
    est_c, tru_c = est - est.mean(axis=0), tru - tru.mean(axis=0)
    u, _, vt = np.linalg.svd(est_c.T @ tru_c)
    rotation = u @ vt  # orthogonal: a rotation or a reflection, whichever fits better
    fitted = est_c @ rotation + tru.mean(axis=0)
    return {i: float(np.hypot(*(fitted[k] - tru[k]))) for k, i in enumerate(ids)}


def rmse(errors: Mapping[int, float]) -> float:
    return math.sqrt(sum(e * e for e in errors.values()) / len(errors))
