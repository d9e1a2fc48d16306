"""Fitting eq. 1: recovering simulated parameters, robustness, per-sensor fits, ADC, bad input."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from snapd.domain import Sample
from snapd.estimator import (
    CalibrationError,
    MeasurementError,
    adc_to_dbm,
    dbm_to_adc,
    fit_calibration,
    fit_path_loss,
)
from snapd.formats import read_measurements_csv, read_positions_csv

# ../shared/data beside the checkout (SNAPD_SHARED_DATA overrides), as benchmarks/shared_data.py.
PATWARI = (
    Path(os.environ.get("SNAPD_SHARED_DATA") or Path(__file__).resolve().parents[3] / "shared" / "data")
    / "patwari44"
)


def _layout(n: int, rng: np.random.Generator, size: float = 20.0) -> dict[int, tuple[float, float]]:
    pts = rng.uniform(0.0, size, size=(n, 2))
    return {i + 1: (float(x), float(y)) for i, (x, y) in enumerate(pts)}


def _dist(p: dict[int, tuple[float, float]], i: int, j: int) -> float:
    return math.dist(p[i], p[j])


def _simulate(
    positions: dict[int, tuple[float, float]],
    rng: np.random.Generator,
    *,
    a: float = -25.0,
    c: float = -45.0,
    sigma: float = 2.0,
    per_rx_a: dict[int, float] | None = None,
    per_rx_c: dict[int, float] | None = None,
    tx_offset: dict[int, float] | None = None,
    repeats: int = 1,
    fast: float = 0.5,
) -> list[Sample]:
    samples = []
    for i in positions:
        for j in positions:
            if i == j:
                continue
            aj = (per_rx_a or {}).get(j, a)
            cj = (per_rx_c or {}).get(j, c)
            mean = aj * math.log10(_dist(positions, i, j)) + cj + (tx_offset or {}).get(i, 0.0)
            static = rng.normal(0.0, sigma)
            for _ in range(repeats):
                samples.append(Sample(tx=i, rx=j, rssi=mean + static + rng.normal(0.0, fast)))
    return samples


def test_network_fit_recovers_simulated_parameters() -> None:
    rng = np.random.default_rng(1)
    pos = _layout(30, rng)
    fit = fit_calibration(_simulate(pos, rng, repeats=3), pos)
    net = fit.network
    assert abs(net.a - -25.0) < 4 * net.a_stderr
    assert abs(net.c - -45.0) < 4 * net.c_stderr
    assert net.a_stderr < 0.6
    assert fit.calibration.b == 1.0
    assert fit.calibration.a == net.a
    # Link means carry the static shadowing (2 dB) plus 0.5/sqrt(3) of fast fading.
    assert fit.calibration.sigma_db == pytest.approx(math.hypot(2.0, 0.5 / math.sqrt(3)), rel=0.1)
    assert fit.sigma_fast_db == pytest.approx(0.5, rel=0.1)
    assert fit.links == 30 * 29
    assert fit.samples == 3 * 30 * 29
    assert fit.unit == "dbm"
    assert f"n_p = {net.path_loss_exponent:.3f}" in fit.summary()


def test_huber_resists_outliers_that_tilt_least_squares() -> None:
    rng = np.random.default_rng(2)
    d = rng.uniform(1.0, 30.0, 400)
    s = -20.0 * np.log10(d) - 40.0 + rng.normal(0.0, 1.0, d.shape)
    far = d > 15.0
    # Blocked links among the long ones: 25 dB weaker; they pull the OLS slope down.
    hit = np.flatnonzero(far)[:20]
    s[hit] -= 25.0
    robust = fit_path_loss(d, s)
    plain = fit_path_loss(d, s, robust=False)
    assert abs(robust.a - -20.0) < 1.0
    assert abs(plain.a - -20.0) > 2.0 * abs(robust.a - -20.0)
    assert np.all(robust.weights[hit] < 1.0)


def test_outlier_links_are_named() -> None:
    rng = np.random.default_rng(3)
    pos = _layout(12, rng)
    samples = _simulate(pos, rng, sigma=1.0)
    samples = [Sample(s.tx, s.rx, s.rssi - 30.0) if (s.tx, s.rx) == (3, 7) else s for s in samples]
    fit = fit_calibration(samples, pos)
    assert fit.outliers == ((3, 7),)
    assert "3->7" in fit.summary()


def test_per_sensor_fit_recovers_receive_functions_and_transmit_offsets() -> None:
    rng = np.random.default_rng(4)
    pos = _layout(10, rng)
    per_a = {j: -25.0 + rng.normal(0.0, 2.0) for j in pos}
    per_c = {j: -45.0 + rng.normal(0.0, 3.0) for j in pos}
    tx = {i: rng.normal(0.0, 2.0) for i in pos}
    tx[5] = 8.0  # the paper's sensor 5: a hot transmitter
    mean_t = sum(tx.values()) / len(tx)
    tx = {i: t - mean_t for i, t in tx.items()}  # the fit's gauge: offsets sum to 0
    samples = _simulate(pos, rng, sigma=0.2, per_rx_a=per_a, per_rx_c=per_c, tx_offset=tx, fast=0.1)
    fit = fit_calibration(samples, pos, per_sensor=True)
    for j in pos:
        sf = fit.sensors[j]
        assert sf.a is not None
        assert sf.c is not None
        # Slope and intercept trade off along a receiver's own span of distances: judge the slope
        # by its standard error there, the function by its values at the receiver's links.
        logd = np.log10([_dist(pos, i, j) for i in pos if i != j])
        se_a = fit.calibration.sigma_db / (math.sqrt(logd.size) * float(logd.std()))
        assert sf.a == pytest.approx(per_a[j], abs=4 * se_a)
        true_curve = per_a[j] * logd + per_c[j]
        assert np.max(np.abs(sf.a * logd + sf.c - true_curve)) < 0.5
        assert sf.tx_offset_db == pytest.approx(tx[j], abs=0.3)
        node = fit.calibration.nodes[j]
        assert (node.a, node.c, node.tx_offset_db) == (sf.a, sf.c, sf.tx_offset_db)
    assert fit.calibration.sigma_db < 0.4  # the per-sensor model explains the offsets


def test_per_sensor_fit_keeps_the_network_slope_for_a_sensor_with_few_links() -> None:
    rng = np.random.default_rng(5)
    pos = _layout(8, rng)
    samples = [s for s in _simulate(pos, rng, sigma=0.5) if not (s.rx == 8 and s.tx > 2)]
    fit = fit_calibration(samples, pos, per_sensor=True)
    assert fit.sensors[8].links_measured == 2
    assert fit.sensors[8].a is not None  # the shared slope
    assert any("sensor(s) 8" in note for note in fit.notes)
    assert fit.sensors[8].a != fit.sensors[1].a


def test_adc_conversion_round_trip_and_slope_sign() -> None:
    for dbm in (-95.0, -60.0, -20.0):
        for battery in (2600, 3000, 3300):
            assert adc_to_dbm(dbm_to_adc(dbm, battery), battery) == pytest.approx(dbm, abs=1e-9)
    # docs/protocol.md section 5 by hand: 3000 mV, ADC 512 -> 1.5 V -> -51.3 * 1.5 - 49.2 dBm
    assert adc_to_dbm(512, 3000) == pytest.approx(-126.15)
    assert adc_to_dbm(512, 3000, band_mhz=916) == pytest.approx(-120.5)


def test_adc_readings_fit_in_adc_and_in_dbm() -> None:
    rng = np.random.default_rng(6)
    pos = _layout(15, rng)
    battery = {i: int(rng.integers(2700, 3300)) for i in pos}
    dbm = _simulate(pos, rng, a=-25.0, c=-45.0, sigma=1.5)
    adc = [
        Sample(s.tx, s.rx, dbm_to_adc(s.rssi, battery[s.rx]), kind="adc", battery_mv=battery[s.rx])
        for s in dbm
    ]
    in_dbm = fit_calibration(adc, pos, unit="dbm")
    assert in_dbm.network.a == pytest.approx(fit_calibration(dbm, pos).network.a, abs=1e-6)
    in_adc = fit_calibration(adc, pos)
    assert in_adc.unit == "adc"
    assert in_adc.calibration.unit == "adc"
    assert in_adc.network.a > 0  # a higher ADC value is a weaker signal
    # In ADC counts a is no path-loss exponent: the summary must not call it one.
    assert "path-loss exponent" not in in_adc.summary()
    assert "ADC counts per decade" in in_adc.summary()
    assert f"path-loss exponent n_p = {in_dbm.network.path_loss_exponent:.3f}" in in_dbm.summary()
    assert in_dbm.network.path_loss_exponent == pytest.approx(2.5, abs=0.3)


def test_adc_without_battery_cannot_become_dbm() -> None:
    rng = np.random.default_rng(7)
    pos = _layout(5, rng)
    samples = [Sample(s.tx, s.rx, 500.0, kind="adc") for s in _simulate(pos, rng)]
    with pytest.raises(MeasurementError, match="battery_mv"):
        fit_calibration(samples, pos, unit="dbm")


def test_bad_inputs_give_clear_errors() -> None:
    rng = np.random.default_rng(8)
    pos = _layout(6, rng)
    good = _simulate(pos, rng)
    with pytest.raises(CalibrationError, match="no samples"):
        fit_calibration([], pos)
    with pytest.raises(CalibrationError, match="at least 3 links"):
        fit_calibration(good[:2], pos)
    with pytest.raises(CalibrationError, match=r"no known position for sensor\(s\) 6"):
        fit_calibration(good, {k: v for k, v in pos.items() if k != 6})
    same = dict(pos)
    same[2] = same[1]
    with pytest.raises(CalibrationError, match="same position"):
        fit_calibration(good, same)
    triangle = {1: (0.0, 0.0), 2: (2.0, 0.0), 3: (1.0, math.sqrt(3.0))}
    with pytest.raises(CalibrationError, match=r"every link is about 2 m"):
        fit_calibration(_simulate(triangle, rng), triangle)
    flat = [Sample(s.tx, s.rx, -60.0 + float(rng.normal(0.0, 3.0))) for s in good]
    with pytest.raises(CalibrationError, match=r"does not depend on distance|opposite"):
        fit_calibration(flat, pos)
    constant = [Sample(s.tx, s.rx, -60.0) for s in good]
    with pytest.raises(CalibrationError, match="does not depend on distance"):
        fit_calibration(constant, pos)
    rising = [Sample(s.tx, s.rx, -100.0 + 30.0 * math.log10(_dist(pos, s.tx, s.rx))) for s in good]
    with pytest.raises(CalibrationError, match="opposite"):
        fit_calibration(rising, pos)
    with pytest.raises(CalibrationError, match="3 distances but 2"):
        fit_path_loss([1.0, 2.0, 3.0], [1.0, 2.0])
    with pytest.raises(CalibrationError, match="finite"):
        fit_path_loss([1.0, 2.0, math.nan], [1.0, 2.0, 3.0])
    with pytest.raises(CalibrationError, match="zero or negative"):
        fit_path_loss([1.0, 2.0, 0.0], [1.0, 2.0, 3.0])


def test_per_sensor_fit_with_too_few_links_says_so() -> None:
    pos = {1: (0.0, 0.0), 2: (3.0, 0.0), 3: (0.0, 5.0)}
    samples = [Sample(1, 2, -50.0), Sample(2, 3, -60.1), Sample(3, 1, -58.0), Sample(1, 3, -58.5)]
    with pytest.raises(CalibrationError, match="too few for a per-sensor calibration"):
        fit_calibration(samples, pos, per_sensor=True)


def test_noise_free_data_recovered_and_sigma_floored() -> None:
    pos = _layout(8, np.random.default_rng(9))
    exact = [Sample(i, j, -22.0 * math.log10(_dist(pos, i, j)) - 41.0) for i in pos for j in pos if i != j]
    fit = fit_calibration(exact, pos)
    assert fit.network.a == pytest.approx(-22.0, abs=1e-6)
    assert fit.network.c == pytest.approx(-41.0, abs=1e-6)
    assert fit.calibration.sigma_db == 0.1
    assert any("floor" in note for note in fit.notes)


@pytest.mark.skipif(not PATWARI.is_dir(), reason="the Patwari 44-node data set is not on this machine")
def test_patwari_free_fit_matches_the_published_figures() -> None:
    samples = read_measurements_csv(PATWARI / "measurements.csv")
    positions = read_positions_csv(PATWARI / "positions.csv")
    fit = fit_calibration(samples, positions, robust=False)
    # docs/estimation.md: free fit n_p 2.01, P0 -40.11 dBm, sigma 3.86 dB
    assert fit.network.path_loss_exponent == pytest.approx(2.01, abs=0.005)
    assert fit.network.c == pytest.approx(-40.11, abs=0.005)
    assert fit.calibration.sigma_db == pytest.approx(3.86, abs=0.005)
