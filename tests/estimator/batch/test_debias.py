"""The layout's size corrected by a parametric bootstrap of the fit (``batch.debias``): the scale
measure, the likelihood's spread it finds at high noise, that it only shrinks, leaves anchors and
other models alone, and that ``locate`` reports it (seeded, the same answer twice)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, locate
from snapd.estimator.batch import debias, pipeline
from snapd.estimator.model import Measurements
from snapd.estimator.synthetic import random_layout, simulate

# sigma / n_p = 1.7 (Patwari's office), ten sensors: the likelihood's layout is spread too wide.
CAL = Calibration(a=-23.0, c=-40.0, sigma_db=3.9)
# The ml solve alone with anchors too (no midpoint with the ranges solve: ``batch.blend``).
OPTS = LocateOptions(covariance=False, offsets="off", shadowing="uniform", blend="off")


def _network(seed: int, n: int = 10) -> tuple[np.ndarray, Measurements]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 3.0 * math.sqrt(n), rng)
    return truth, simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)


def test_similarity_scale_of_a_scaled_rotated_layout() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(0.0, 10.0, (12, 2))
    theta = 0.7
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    wide = 1.25 * xy @ R.T + np.array([3.0, -2.0])
    assert math.isclose(debias.similarity_scale(wide, xy), 1 / 1.25, rel_tol=1e-9)
    assert math.isclose(debias.similarity_scale(xy, wide), 1.25, rel_tol=1e-9)
    assert debias.similarity_scale(np.zeros((3, 2)), xy[:3]) == 1.0


def test_the_replicates_find_the_likelihoods_spread_at_high_noise() -> None:
    scales = []
    for seed in range(4):
        _, meas = _network(seed)
        fit = pipeline.fit(meas, CAL, {}, OPTS)
        scales.append(debias.replicate_scale(fit.problem, fit.result, fit.active, seed=0))
    assert all(0.7 < s < 1.0 for s in scales), scales
    assert float(np.mean(scales)) < 0.97


def test_the_correction_only_shrinks_and_keeps_the_anchors() -> None:
    truth, meas = _network(2)
    anchors = {k + 1: (float(truth[k, 0]), float(truth[k, 1])) for k in (0, 1, 2, 3)}
    plain = pipeline.fit(meas, CAL, anchors, OPTS)
    fixed = pipeline.fit(meas, CAL, anchors, replace(OPTS, debias="scale"))
    assert fixed.replicate_scale is not None
    assert fixed.size_factor == min(fixed.replicate_scale, 1.0) < 1.0
    a = plain.anchor_idx
    assert np.array_equal(fixed.result.positions[a], plain.result.positions[a])
    moved = np.setdiff1d(plain.active, a)
    ratio = debias.similarity_scale(fixed.result.positions[moved], plain.result.positions[moved])
    assert math.isclose(ratio, 1 / fixed.size_factor, rel_tol=1e-9)
    # The cost is the objective at the corrected layout, not at the optimum: no lower.
    assert fixed.result.cost >= plain.result.cost - 1e-9


def test_a_replicate_scale_above_one_is_not_applied(monkeypatch: pytest.MonkeyPatch) -> None:
    # Replicates that come back narrower than the answer (seen only on fits that broke the model:
    # walls) would enlarge it: the correction leaves the answer as it is.
    _, meas = _network(1)
    fit = pipeline.fit(meas, CAL, {}, OPTS)
    monkeypatch.setattr(debias, "replicate_scale", lambda *args, **kwargs: 1.05)
    out = debias.correct(fit.problem, fit.result, fit.active, fit.anchor_idx, seed=0)
    assert out.replicate_scale == 1.05
    assert out.factor == 1.0
    assert out.result is fit.result


def test_other_models_and_large_networks_are_left_alone() -> None:
    _, meas = _network(3)
    ranges = pipeline.fit(meas, CAL, {}, replace(OPTS, solver="ranges", debias="scale"))
    assert ranges.size_factor == 1.0
    assert ranges.replicate_scale is None
    fit = pipeline.fit(meas, CAL, {}, OPTS)
    assert not debias.applies(fit.problem, 3, debias.LIMIT + 1)
    assert not debias.applies(fit.problem, 2, 10)


def test_locate_reports_the_correction_and_is_seeded() -> None:
    _truth, meas = _network(0)
    opts = replace(OPTS, debias="scale")
    one, two = locate(meas, CAL, options=opts), locate(meas, CAL, options=opts)
    assert one.info["size_factor"] == two.info["size_factor"] < 1.0
    assert one.info["replicate_scale"] is not None
    assert one.xy() == two.xy()
    off = locate(meas, CAL, options=OPTS)
    assert off.info["size_factor"] == 1.0
    assert off.info["replicate_scale"] is None
