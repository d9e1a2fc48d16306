"""The offsets' prior measured by the pairs' two directions, and the fit's offsets judged by it
(issue 12, the walled hall: offsets that absorb walls and fold the layout)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from benchmarks import reciprocal_gains
from snapd.estimator import LocateOptions, Measurements, trust
from snapd.estimator.batch import pipeline
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.offsets import consistent, measured_sigma
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples
from tests.timeouts import scaled


def _differences(rng: np.random.Generator, t: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``t - r`` as ``trust.asymmetry`` gives it: estimated with a std of 0.15 dB, median-centred."""
    std = np.full(t.shape[0], 0.15)
    u = t - r + rng.normal(0.0, 0.15, t.shape[0])
    return u - np.median(u), std


def test_the_directions_measure_the_offsets_spread() -> None:
    rng = np.random.default_rng(3)
    t, r = rng.normal(0.0, 1.5, 200), rng.normal(0.0, 1.5, 200)
    got = measured_sigma(*_differences(rng, t, r))
    assert got is not None
    assert got == pytest.approx(1.5, rel=0.15)


def test_no_spread_one_hot_sensor_or_too_few_sensors_measure_nothing() -> None:
    rng = np.random.default_rng(4)
    zero = np.zeros(60)
    # Radios whose two sides move together (or none biased): the differences are only noise.
    assert measured_sigma(*_differences(rng, zero, zero)) is None
    # One hot transmitter among clean sensors: the differences show it, but no spread of the rest.
    hot = zero.copy()
    hot[7] = 6.0
    u, std = _differences(rng, hot, zero)
    assert float(np.sum((u / std) ** 2)) > 1000.0
    assert measured_sigma(u, std) is None
    assert measured_sigma(np.array([1.0, -1.0]), np.array([0.1, 0.1])) is None
    # Unmeasured sensors (nan) are left out.
    t, r = rng.normal(0.0, 1.0, 80), rng.normal(0.0, 1.0, 80)
    u, std = _differences(rng, t, r)
    u[:10] = np.nan
    assert measured_sigma(u, std) == pytest.approx(1.0, rel=0.25)


def test_fitted_offsets_are_judged_by_the_measured_spread() -> None:
    rng = np.random.default_rng(5)
    sigma = 1.0
    radios = rng.normal(0.0, math.sqrt(2.0) * sigma, 100)  # t_i + r_i of independent sides
    assert consistent(radios, sigma)
    assert consistent(0.7 * radios, sigma)  # shrunk towards the prior, as a fit gives them
    # A few strongly biased sensors are the prior's robust tail, not a misfit.
    few = radios.copy()
    few[:4] = [9.0, -8.0, 12.0, 7.0]
    assert consistent(few, sigma)
    # A bulk of offsets four times wider than the radios' is something else they absorbed.
    assert not consistent(4.0 * radios, sigma)


@pytest.mark.slow
def test_the_hall_leaves_the_wall_absorbing_offsets_out() -> None:
    # sim://hall seed 2 (100 sensors, 12 dB walls, 1 dB transmit and receive offsets): the offsets'
    # likelihood-ratio test keeps offsets of +-10 to 50 dB that absorb the walls and fold the
    # layout (17.4 m). The directions measure 1 dB, the fit's offsets are four times wider: left
    # out, and the walls' mixture tested again without them. Measured 2.93 m (docs/benchmarks.md).
    sc = load_scenario("hall")
    samples = round_samples(sc, polls=20, seed=2)
    meas = Measurements.from_samples(samples, sc.calibration)
    truth = sc.truth()
    xy = np.array([truth[int(k)] for k in meas.node_ids])
    u, std = trust.asymmetry(links_for(meas, "separate"))
    assert measured_sigma(u, std) == pytest.approx(1.0, abs=0.2)
    t0 = time.monotonic()
    # The ml solve's own model choice (``blend = "off"``: by default the misfit test then reports
    # the ranges solve here, 3.08 m; ``batch.blend``).
    fit = pipeline.fit(meas, sc.calibration, {}, LocateOptions(covariance=False, blend="off"))
    assert time.monotonic() - t0 < scaled(120.0)
    assert not fit.problem.offsets
    assert fit.problem.excess is not None
    assert aligned_rmse(fit.result.positions, xy) < 4.0


def test_a_reciprocal_gain_keeps_its_offsets() -> None:
    # 30 sensors whose offsets share a gain (t_i = g_i + e_i, r_i = g_i + f_i; g of 3 dB std, e and f
    # of 0.7 dB): the directions measure only e - f (0.5 dB per side) and, as the prior, shrank the
    # offsets away (3.70 m on this draw, 1.43 m with the option's prior). The fit's offsets are
    # consistent with the directions, so they are solved again under offset_sigma_db and kept.
    case = reciprocal_gains.draw(3.0, 0.7, 4)
    u, std = trust.asymmetry(links_for(case.measurements, "separate"))
    measured = measured_sigma(u, std)
    assert measured is not None
    assert measured < 1.0
    t0 = time.monotonic()
    fit = pipeline.fit(case.measurements, case.calibration, {}, LocateOptions(covariance=False))
    assert time.monotonic() - t0 < scaled(30.0)
    assert fit.problem.offsets
    assert fit.problem.offset_sigma_db == pytest.approx(LocateOptions().offset_sigma_db)
    on = pipeline.fit(case.measurements, case.calibration, {}, LocateOptions(covariance=False, offsets="on"))
    got = aligned_rmse(fit.result.positions, case.truth)
    assert got < 1.1 * aligned_rmse(on.result.positions, case.truth)
    assert got < 2.0
