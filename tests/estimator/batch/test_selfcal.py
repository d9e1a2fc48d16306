"""Self-calibration (``LocateOptions.calibrate``, ``batch.selfcal``): a and c estimated with the
positions from the handed calibration as a prior; what the positions JSON says about it; the check
that warns about a calibration the data contradict even when refinement is off.

Small seeded networks of the model's own channel (12 sensors, 10 m square, 2 dB shadowing):
a few solves of well under a second each.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from snapd.domain import CalibrationOrigin, CalibrationSource
from snapd.estimator import Calibration, LocateOptions, MeasurementError, Measurements, locate
from snapd.estimator.calibration import units_per_db
from snapd.estimator.synthetic import random_layout, simulate
from snapd.formats import from_estimate, positions_to_dict
from snapd.http.schemas import PositionsOut

A, C = -25.0, -40.0
RIGHT = Calibration(a=A, c=C, sigma_db=2.0)
WRONG = Calibration(a=0.8 * A, c=C + 5.0, sigma_db=2.0)  # a off by 20 %, c by 5 dB
FAST = LocateOptions(covariance=False)  # calibrate: its default, off


def _network(seed: int = 3) -> tuple[Measurements, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    xy = random_layout(12, 10.0, rng)
    meas = simulate(xy, a=A, c=C, sigma_db=2.0, rng=rng, samples=3, sigma_fast_db=1.0)
    return meas, {k + 1: (float(x), float(y)) for k, (x, y) in enumerate(xy)}


def _corners(truth: dict[int, tuple[float, float]]) -> dict[int, tuple[float, float]]:
    picked: dict[int, tuple[float, float]] = {}
    for q in ((0.0, 0.0), (10.0, 0.0), (0.0, 10.0), (10.0, 10.0)):
        k = min(truth, key=lambda i: math.dist(truth[i], q))
        picked[k] = truth[k]
    return picked


def _rmse(xy: dict[int, tuple[float, float]], truth: dict[int, tuple[float, float]], skip: set[int]) -> float:
    err = [math.dist(xy[i], truth[i]) for i in truth if i not in skip]
    return float(np.sqrt(np.mean(np.square(err))))


def test_anchored_refinement_recovers_a_and_c_and_the_positions() -> None:
    meas, truth = _network()
    anchors = _corners(truth)
    off = locate(meas, WRONG, anchors=anchors, options=LocateOptions(calibrate="off", covariance=False))
    on = locate(meas, WRONG, anchors=anchors, options=LocateOptions(calibrate="on", covariance=False))
    ref = on.info["calibration_refined"]
    assert ref["refined"] == ["a", "c"]
    assert abs(ref["a"] - A) < 0.1 * abs(A), ref
    assert abs(ref["c"] - C) < 2.0, ref
    assert 0.0 < ref["a_std"] < 0.25 * abs(WRONG.a)
    assert 0.0 < ref["c_std"] < 6.0
    assert ref["prior"] == {"a": WRONG.a, "c": WRONG.c, "a_std": 0.25 * abs(WRONG.a), "c_std": 6.0}
    skip = set(anchors)
    assert _rmse(on.xy(), truth, skip) < 0.7 * _rmse(off.xy(), truth, skip)


def test_a_contradicted_calibration_warns_when_refinement_is_off() -> None:
    meas, truth = _network()
    anchors = _corners(truth)
    wrong = locate(meas, WRONG, anchors=anchors, options=FAST)  # calibrate's default: off
    assert wrong.info["calibration_refined"]["refined"] == []
    (warning,) = wrong.info["warnings"]
    assert "contradict the calibration" in warning
    assert "not refined" in warning
    assert wrong.info["calibration_refined"]["check"]["contradicts"] is True
    right = locate(meas, RIGHT, anchors=anchors, options=FAST)
    assert "warnings" not in right.info
    assert right.info["calibration_refined"]["check"]["contradicts"] is False


def test_anchor_free_refines_a_only_and_keeps_c() -> None:
    meas, _ = _network()
    wrong_a = Calibration(a=0.8 * A, c=C, sigma_db=2.0)
    on = locate(meas, wrong_a, options=LocateOptions(calibrate="on", covariance=False))
    ref = on.info["calibration_refined"]
    assert ref["refined"] == ["a"]
    assert ref["c"] == C
    assert ref["c_std"] is None
    assert abs(ref["a"] - A) < abs(wrong_a.a - A)


def test_the_positions_json_says_refined_with_the_values_and_their_std() -> None:
    meas, truth = _network()
    on = locate(meas, WRONG, anchors=_corners(truth), options=LocateOptions(calibrate="on", covariance=False))
    handed = CalibrationOrigin(CalibrationSource.HANDED, "site.toml")
    served = positions_to_dict(from_estimate(on, stage="final", calibration=WRONG, origin=handed))
    cal = served["calibration"]
    ref = on.info["calibration_refined"]
    assert cal["source"] == "refined"
    assert cal["name"] == "handed (site.toml)"
    assert (cal["a"], cal["c"], cal["a_std"], cal["c_std"]) == (
        ref["a"],
        ref["c"],
        ref["a_std"],
        ref["c_std"],
    )
    PositionsOut.model_validate(served)
    off = locate(meas, WRONG, anchors=_corners(truth), options=FAST)
    plain = positions_to_dict(from_estimate(off, stage="final", calibration=WRONG, origin=handed))
    assert plain["calibration"]["source"] == "handed"
    assert plain["calibration"]["a"] == WRONG.a
    assert "a_std" not in plain["calibration"]


def test_a_bad_calibrate_choice_is_named() -> None:
    with pytest.raises(MeasurementError, match="calibrate 'maybe' is not one of auto, on, off"):
        LocateOptions(calibrate="maybe")  # type: ignore[arg-type]


def test_the_prior_on_c_is_six_db_in_adc_counts_too() -> None:
    # An ADC calibration's c is in counts (6.65 a dB): a prior of 6 counts would be 0.9 dB.
    meas, truth = _network()
    adc = dataclasses.replace(meas, unit="adc", rssi=-6.65 * meas.rssi)  # counts fall as power rises
    cal = Calibration(unit="adc", a=-A * 6.65, c=-C * 6.65, sigma_db=2.0 * 6.65)
    p = locate(adc, cal, anchors=_corners(truth), options=LocateOptions(covariance=False, calibrate="on"))
    prior = p.info["calibration_refined"]["prior"]
    assert prior["c_std"] == pytest.approx(6.0 * abs(units_per_db("adc")))
    assert prior["a_std"] == pytest.approx(0.25 * abs(cal.a))
