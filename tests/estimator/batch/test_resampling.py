"""The bootstrap's calibration of the 95 % region: the replicates' own quantile, not their mean."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, locate
from snapd.estimator.batch import resampling
from snapd.estimator.synthetic import random_layout, simulate
from snapd.estimator.uncertainty import CHI2_2_95


def _held(distances: np.ndarray, factors: np.ndarray) -> float:
    """Share of the replicates inside each node's 95 % ellipse after its factor."""
    return float((distances <= CHI2_2_95 * factors[None, :]).mean())


def _heavy(rng: np.random.Generator, replicates: int, scale: np.ndarray) -> np.ndarray:
    # A scale mixture of chi²_2: 80 % at 1, 20 % at 10 (a frame motion or a fold in some
    # replicates), each node with its own scale: mean 2.8 x chi²_2's, a far heavier tail.
    nodes = scale.shape[0]
    mix = np.where(rng.random((replicates, nodes)) < 0.2, 10.0, 1.0)
    return np.asarray(rng.chisquare(2, size=(replicates, nodes)) * mix * scale[None, :])


def test_the_region_holds_the_replicates_95_percent_quantile_on_a_heavy_tail() -> None:
    rng = np.random.default_rng(12)
    scale = rng.uniform(0.8, 1.6, size=30)
    d = _heavy(rng, 24, scale)
    rank = np.full(30, 2)
    factors, tail = resampling.calibrated(d, rank)
    # The mean's factor alone (the rule before: mean distance over the rank) holds far fewer.
    by_mean = np.maximum(1.0, d.mean(axis=0) / 2.0)
    assert tail > 1.3
    assert _held(d, factors) == pytest.approx(0.95, abs=0.015)
    # On fresh draws of the same distribution (what the region is for): 95 % held, against
    # about 91 % by the mean's factor.
    fresh = _heavy(np.random.default_rng(13), 4000, scale)
    assert _held(fresh, by_mean) < 0.925
    assert _held(fresh, factors) == pytest.approx(0.95, abs=0.02)


def test_a_gaussian_spread_keeps_the_means_factor() -> None:
    rng = np.random.default_rng(3)
    scale = rng.uniform(1.0, 3.0, size=40)
    d = rng.chisquare(2, size=(24, 40)) * scale[None, :]
    factors, tail = resampling.calibrated(d, np.full(40, 2))
    assert tail == pytest.approx(1.0, abs=0.12)
    np.testing.assert_allclose(factors, np.maximum(1.0, d.mean(axis=0) / 2.0 * tail))


def test_the_factor_is_never_below_one_and_small_pools_leave_the_tail_alone() -> None:
    rng = np.random.default_rng(5)
    d = 0.1 * rng.chisquare(2, size=(24, 6))
    factors, _ = resampling.calibrated(d, np.array([2, 2, 2, 1, 0, 2]))
    assert factors.min() == 1.0
    few, tail = resampling.calibrated(rng.chisquare(2, size=(3, 4)) * 9.0, np.full(4, 2))
    assert tail == 1.0  # 12 pooled distances: no 95 % quantile from them
    assert few.min() >= 1.0


def test_the_report_serves_the_calibrated_tail() -> None:
    cal = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)
    truth = random_layout(12, 10.0, np.random.default_rng(21))
    meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=np.random.default_rng(22))
    p = locate(meas, cal, options=LocateOptions(offsets="off"))
    assert p.info["bootstrap_tail"] > 0.0
    assert p.info["bootstrap_inflation_max"] >= 1.0
