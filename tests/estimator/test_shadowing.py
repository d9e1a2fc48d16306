"""Heteroscedastic shadowing: the slope's estimate, its test, and what it does to ``locate``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from snapd.estimator import (
    Calibration,
    LocateOptions,
    MeasurementError,
    Measurements,
    Positions,
    locate,
    shadowing,
)
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.model import group_links
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)


def _xy(p: Positions) -> np.ndarray:
    return np.array([[n.x, n.y] for n in sorted(p.nodes, key=lambda n: n.id)])


def _sloped_network(n: int, beta: float, seed: int) -> tuple[np.ndarray, Measurements]:
    """All pairs, shadowing std ``(d / d_ref) ** -beta`` with mean variance ``CAL.sigma_db²``."""
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 3.0 * math.sqrt(n), rng)
    i, j = np.triu_indices(n, 1)
    d = np.hypot(*(truth[i] - truth[j]).T)
    std = d**-beta
    std *= CAL.sigma_db / math.sqrt(float(np.mean(std * std)))
    rssi = CAL.c + CAL.a * np.log10(d) + rng.normal(0.0, 1.0, d.shape[0]) * std
    return truth, Measurements.from_arrays(i + 1, j + 1, rssi)


@pytest.mark.parametrize("beta", [0.0, 0.4, 0.8])
def test_the_slope_of_known_residuals_is_recovered(beta: float) -> None:
    rng = np.random.default_rng(3)
    z = np.log10(rng.uniform(0.5, 20.0, 20000))
    e = rng.normal(0.0, 1.0, z.shape[0]) * 3.0 * 10.0 ** (-beta * z)
    fit = shadowing.estimate_slope(e, z)
    assert fit.beta == pytest.approx(beta, abs=0.03)
    assert fit.significant == (beta > 0.0)


def test_leverage_undoes_what_the_fit_absorbed() -> None:
    rng = np.random.default_rng(4)
    z = np.log10(rng.uniform(0.5, 20.0, 5000))
    e = rng.normal(0.0, 3.0, z.shape[0])
    # A fit that absorbed most of the short links' residuals: var (1 - h) with h large at short range.
    h = np.clip(0.6 - 0.5 * z / z.max(), 0.0, 0.9)
    shrunk = e * np.sqrt(1.0 - h)
    assert shadowing.estimate_slope(shrunk, z).beta == 0.0  # looks like less noise on short links
    assert shadowing.estimate_slope(shrunk, z, h).beta < 0.03


def test_leverages_of_a_plain_regression() -> None:
    rng = np.random.default_rng(5)
    X = rng.normal(size=(50, 3))
    h = shadowing.leverages(X, 50)
    np.testing.assert_allclose(h, np.diag(X @ np.linalg.pinv(X)), atol=1e-12)
    assert h.sum() == pytest.approx(3.0)


def test_a_biased_sensor_does_not_pass_for_a_slope() -> None:
    n = 6
    i, j = np.triu_indices(n, 1)
    tx = np.concatenate([i, j])
    rx = np.concatenate([j, i])
    links = group_links(n, tx.astype(np.intp), rx.astype(np.intp), np.zeros(tx.shape[0]))
    e = np.where(links.tx == 0, 6.0, 0.0) + np.random.default_rng(6).normal(0.0, 0.1, links.size)
    cleared = shadowing.without_node_means(e, links)
    assert float(np.abs(cleared).max()) < 0.5


def test_scale_keeps_the_mean_variance() -> None:
    z = np.log10(np.array([0.5, 1.0, 4.0, 12.0]))
    g = shadowing.static_scale(z, 0.5)
    assert float(np.mean(g * g)) == pytest.approx(1.0)
    assert g[0] > g[-1]
    np.testing.assert_allclose(shadowing.static_scale(z, 0.0), 1.0)


def test_bad_input_is_a_clear_error() -> None:
    z = np.zeros(5)
    with pytest.raises(MeasurementError):
        shadowing.estimate_slope(np.zeros(4), z)
    with pytest.raises(MeasurementError):
        shadowing.estimate_slope(np.array([1.0, np.nan, 0.0, 1.0, 2.0]), z)
    with pytest.raises(MeasurementError):
        shadowing.estimate_slope(np.ones(5), z, np.full(5, 1.0))
    with pytest.raises(MeasurementError):
        shadowing.static_scale(z, 1.5)
    with pytest.raises(MeasurementError):
        shadowing.log_range(np.array([1.0, 0.0]))
    with pytest.raises(MeasurementError):
        LocateOptions(shadowing="sloped")  # type: ignore[arg-type]


def test_noise_free_data_is_recovered_with_the_slope_forced_on() -> None:
    rng = np.random.default_rng(1)
    truth = random_layout(12, 10.0, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=0.0, rng=rng)
    for law in ("distance", "power"):
        opts = LocateOptions(shadowing=law, offsets="off")
        p = locate(meas, CAL, options=opts)
        assert aligned_rmse(_xy(p), truth) < 1e-6


def test_uniform_shadowing_keeps_the_uniform_model() -> None:
    for seed in range(3):
        rng = np.random.default_rng(seed)
        truth = random_layout(30, 16.0, rng)
        meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
        p = locate(meas, CAL, options=LocateOptions(covariance=False))
        assert p.info["shadowing_slope"] == 0.0


def test_a_network_with_sloped_shadowing_is_located_better_with_the_slope() -> None:
    uniform, sloped, slopes = [], [], []
    for seed in range(6):
        truth, meas = _sloped_network(40, 1.0, seed)
        u = locate(meas, CAL, options=LocateOptions(shadowing="uniform", covariance=False))
        s = locate(meas, CAL, options=LocateOptions(covariance=False))
        uniform.append(aligned_rmse(_xy(u), truth))
        sloped.append(aligned_rmse(_xy(s), truth))
        slopes.append(s.info["shadowing_slope"])
    assert all(0.7 < b <= shadowing.BETA_MAX for b in slopes)
    assert float(np.mean(sloped)) < 0.8 * float(np.mean(uniform))
    assert sum(s < u for s, u in zip(sloped, uniform, strict=True)) == len(uniform)
