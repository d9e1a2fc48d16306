"""The excess-loss mixture (walls): its loss, its estimate, and the pipeline's use of it."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, Measurements, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.excess import ExcessLoss, estimate, huber_normalizer
from snapd.estimator.robust import HUBER_K, huber_cost, huber_weights

CAL = Calibration(unit="dbm", a=-30.0, b=1.0, c=-40.0, sigma_db=3.0)


def test_huber_normalizer_integrates_the_density() -> None:
    u = np.linspace(-60.0, 60.0, 400001)
    rho = np.where(np.abs(u) <= HUBER_K, 0.5 * u * u, HUBER_K * np.abs(u) - 0.5 * HUBER_K**2)
    assert float(np.trapezoid(np.exp(-rho), u)) == pytest.approx(huber_normalizer(HUBER_K), rel=1e-6)


def test_a_negligible_weight_is_hubers_loss() -> None:
    e = np.random.default_rng(1).normal(0.0, 2.0, 200)
    loss = ExcessLoss(1e-12, 2.0, HUBER_K)
    assert loss.cost(e) == pytest.approx(huber_cost(e, HUBER_K), abs=1e-8)
    np.testing.assert_allclose(loss.psi(e), huber_weights(e, HUBER_K) * e, atol=1e-9)
    np.testing.assert_allclose(loss.weights(e), huber_weights(e, HUBER_K), atol=1e-9)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_psi_is_the_costs_derivative_and_the_tail_is_bounded(sign: float) -> None:
    loss = ExcessLoss(0.4, 2.5, HUBER_K, sign)
    e = np.linspace(-12.0, 12.0, 97) + 0.013
    h = 1e-6
    numeric = (loss.costs(e + h) - loss.costs(e - h)) / (2 * h)
    np.testing.assert_allclose(loss.psi(e), numeric, rtol=1e-5, atol=1e-6)
    assert np.all(loss.weights(e) > 0.0)
    # A large loss (negative residual in dBm) pulls with about 1/scale, less than Huber's k.
    far = loss.psi(np.array([-40.0 * sign]))[0] * sign
    assert far == pytest.approx(-1.0 / 2.5, rel=1e-3)
    # A large gain is not a wall: Huber's k.
    assert loss.psi(np.array([40.0 * sign]))[0] * sign == pytest.approx(HUBER_K, rel=1e-3)


def test_estimate_finds_one_sided_excess_and_not_symmetric_noise() -> None:
    rng = np.random.default_rng(7)
    clean = rng.normal(0.0, 1.0, 2000)
    assert not estimate(clean, HUBER_K).significant
    blocked = rng.random(2000) < 0.3
    walls = clean - np.where(blocked, rng.exponential(3.0, 2000), 0.0)
    est = estimate(walls, HUBER_K)
    assert est.significant
    assert est.loss.weight == pytest.approx(0.3, abs=0.08)
    assert est.loss.scale == pytest.approx(3.0, rel=0.3)
    # The same excess in ADC counts (a loss raises the count) is found with sign -1 only.
    assert estimate(-walls, HUBER_K, -1.0).loss.weight == pytest.approx(est.loss.weight)
    assert not estimate(-walls, HUBER_K).significant


def _network(seed: int, loss_db: float) -> tuple[Measurements, np.ndarray]:
    """36 sensors on a jittered 4 m grid, every pair measured both ways, and two walls of
    ``loss_db`` (x = 12 m below y = 14 m, y = 12 m right of x = 10 m)."""
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(np.arange(6), np.arange(6)), -1).reshape(-1, 2) * 4.0 + 2.0
    xy = grid + rng.uniform(-1.0, 1.0, grid.shape)
    i, j = np.triu_indices(36, 1)
    d = np.hypot(*(xy[i] - xy[j]).T)

    def crosses(axis: int, at: float, lo: float, hi: float) -> np.ndarray:
        a, b = xy[i][:, axis], xy[j][:, axis]
        t = (at - a) / np.where(b == a, 1e-12, b - a)
        other = xy[i][:, 1 - axis] + t * (xy[j][:, 1 - axis] - xy[i][:, 1 - axis])
        return np.asarray(((a - at) * (b - at) < 0) & (other > lo) & (other < hi), dtype=float)

    walls = crosses(0, 12.0, -1.0, 14.0) + crosses(1, 12.0, 10.0, 30.0)
    mean = -40.0 - 30.0 * np.log10(d) + rng.normal(0.0, 3.0, d.shape[0]) - loss_db * walls
    rssi = np.concatenate([mean, mean]) + rng.normal(0.0, 1.0, 2 * d.shape[0])
    return Measurements.from_arrays(np.r_[i, j] + 1, np.r_[j, i] + 1, rssi), xy


def _rmse(m: Measurements, xy: np.ndarray, mode: str, blend: str = "off") -> tuple[float, object]:
    """RMSE and the kept mixture of the ml solve (``blend = "off"``: the ranges solve that the
    misfit test reports anchor-free on walled data is not what these tests measure)."""
    opts = LocateOptions(covariance=False, excess_loss=mode, blend=blend)  # type: ignore[arg-type]
    p = locate(m, CAL, options=opts)
    return aligned_rmse(np.array([p.xy()[k + 1] for k in range(36)]), xy), p.info["excess_loss"]


def test_an_open_network_keeps_the_old_answer() -> None:
    m, xy = _network(0, 0.0)
    off, _ = _rmse(m, xy, "off")
    auto, kept = _rmse(m, xy, "auto")
    assert kept is None
    assert auto == pytest.approx(off, abs=1e-9)


def test_a_walled_network_is_located_better_with_the_mixture() -> None:
    m, xy = _network(0, 12.0)
    off, _ = _rmse(m, xy, "off")
    auto, kept = _rmse(m, xy, "auto")
    assert isinstance(kept, dict)
    assert kept["weight"] > 0.1
    # Measured: 11.0 m under Huber's loss alone, 9.3 m with the mixture (still folded: see
    # docs/estimation.md, "Walls").
    assert auto < 0.9 * off


def test_by_default_a_walled_network_gets_the_ranges_solve() -> None:
    # The ml fit's residuals are far wider than the calibration's std (``blend.misfit``): the
    # ranges solve is reported, 7.6 m against the mixture's 9.3 m; the open network keeps the ml
    # solve (0.71 m either way).
    m, xy = _network(0, 12.0)
    mixture, _ = _rmse(m, xy, "auto")
    default, _ = _rmse(m, xy, "auto", blend="auto")
    assert default < 0.9 * mixture
    m, xy = _network(0, 0.0)
    assert _rmse(m, xy, "auto", blend="auto")[0] == pytest.approx(_rmse(m, xy, "auto")[0], abs=1e-9)
