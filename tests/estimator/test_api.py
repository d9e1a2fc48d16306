"""``locate``: noise-free recovery, the JSON contract, frames, anchors and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, MeasurementError, Measurements, Positions, locate
from snapd.estimator.coordinates import aligned_rmse, relative_frame
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)


def _xy(p: Positions) -> np.ndarray:
    return np.array([[n.x, n.y] for n in sorted(p.nodes, key=lambda n: n.id)])


def _noise_free(n: int = 12, seed: int = 1) -> tuple[np.ndarray, Measurements]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 10.0, rng)
    return truth, simulate(truth, a=CAL.a, c=CAL.c, sigma_db=0.0, rng=rng)


@pytest.mark.parametrize("solver", ["ml", "ranges", "gauss-newton"])
@pytest.mark.parametrize("bidirectional", ["average", "merge", "separate"])
def test_noise_free_data_is_recovered(solver: str, bidirectional: str) -> None:
    truth, meas = _noise_free()
    opts = LocateOptions(solver=solver, bidirectional=bidirectional, offsets="off")  # type: ignore[arg-type]
    p = locate(meas, CAL, options=opts)
    assert aligned_rmse(_xy(p), truth) < 1e-6
    # The paper's frame: sensor 1 at the origin, 2 on +x, 3 above.
    expect = relative_frame(truth, 0, 1, 2).apply(truth)
    np.testing.assert_allclose(_xy(p), expect, atol=1e-6)


def test_noise_free_with_offsets_on_is_still_exact() -> None:
    truth, meas = _noise_free(15, seed=5)
    p = locate(meas, CAL, options=LocateOptions(offsets="on", bidirectional="separate"))
    assert aligned_rmse(_xy(p), truth) < 1e-6
    assert all(abs(n.tx_offset_db or 0.0) < 1e-6 for n in p.nodes)


def test_a_biased_sensor_is_found_and_compensated_not_spread() -> None:
    rng = np.random.default_rng(5)
    truth = random_layout(15, 12.0, rng)
    # An interior sensor: at the edge a bias is close to a radial shift (ranges all longer).
    biased = int(np.argmin(np.hypot(*(truth - truth.mean(axis=0)).T)))
    bias = np.zeros(15)
    bias[biased] = 8.0
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=0.0, rng=rng, tx_offset_db=bias)
    # A quiet channel (0.1 dB): on a noisy one the MAP trades some geometry against the prior.
    cal = Calibration(a=CAL.a, c=CAL.c, sigma_db=0.1)
    p = locate(meas, cal, options=LocateOptions(offsets="on", bidirectional="separate"))
    # The robust prior pulls the common part of the offsets (a common range factor) a little
    # towards the biased sensor: about 1 % of scale here.
    assert aligned_rmse(_xy(p), truth) < 0.15
    offsets = {n.id: n.tx_offset_db or 0.0 for n in p.nodes}
    assert offsets[biased + 1] == pytest.approx(8.0, abs=0.5)
    assert max(abs(v) for k, v in offsets.items() if k != biased + 1) < 0.5
    assert "biased" in p.by_id()[biased + 1].flags
    # Plain least squares without offsets spreads the bias over the geometry.
    plain = locate(meas, cal, options=LocateOptions(offsets="off", bidirectional="separate", huber_k=None))
    assert aligned_rmse(_xy(plain), truth) > 3 * aligned_rmse(_xy(p), truth)


def test_positions_json_follows_the_interface() -> None:
    truth, _ = _noise_free()
    rng = np.random.default_rng(2)
    noisy = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=3.0, rng=rng)
    doc = locate(noisy, CAL).to_json()
    json.dumps(doc, allow_nan=False)
    assert doc["frame"] == "relative"
    assert doc["stage"] == "final"
    assert [n["id"] for n in doc["nodes"]] == list(range(1, 13))
    for node in doc["nodes"]:
        assert set(node) >= {"id", "x", "y", "cov", "localizable", "flags"}
        assert math.isfinite(node["x"])
        assert math.isfinite(node["y"])
        assert np.asarray(node["cov"]).shape == (2, 2)
    assert doc["nodes"][0]["cov"] == [[0.0, 0.0], [0.0, 0.0]]
    assert doc["nodes"][1]["cov"][1][1] == 0.0


def test_anchors_give_the_absolute_frame() -> None:
    truth, meas = _noise_free(10)
    anchors = {k + 1: (float(truth[k, 0]), float(truth[k, 1])) for k in (0, 3, 7)}
    p = locate(meas, CAL, anchors=anchors)
    assert p.frame == "absolute"
    np.testing.assert_allclose(_xy(p), truth, atol=1e-5)


def test_bad_input_is_a_clear_error() -> None:
    _, meas = _noise_free(6)
    with pytest.raises(MeasurementError, match="sensor 99 is unknown"):
        locate(meas, CAL, anchors={99: (0.0, 0.0), 1: (0.0, 0.0), 2: (1.0, 0.0)})
    with pytest.raises(MeasurementError, match="at least 3 anchors"):
        locate(meas, CAL, anchors={1: (0.0, 0.0)}, options=LocateOptions(frame="absolute"))
    with pytest.raises(MeasurementError, match="a = 0"):
        locate(meas, Calibration(a=0.0))
    with pytest.raises(MeasurementError, match="no measurements"):
        locate([], CAL)
    with pytest.raises(MeasurementError, match="not two finite numbers"):
        locate(meas, CAL, anchors={1: (math.nan, 0.0), 2: (0.0, 1.0), 3: (1.0, 1.0)})
    with pytest.raises(MeasurementError, match="solver"):
        LocateOptions(solver="magic")  # type: ignore[arg-type]


def test_a_node_without_links_and_a_dangling_node_are_flagged_not_invented() -> None:
    _, meas = _noise_free(8)
    # Sensor 20 is declared but never heard; sensor 21 is heard only by sensor 1.
    extra = Measurements.from_arrays(
        np.r_[meas.node_ids[meas.tx], 21],
        np.r_[meas.node_ids[meas.rx], 1],
        np.r_[meas.rssi, -50.0],
        nodes=[20],
    )
    p = locate(extra, CAL).by_id()
    assert p[20].flags == ("no_links",)
    assert not p[20].localizable
    assert "too_few_links" in p[21].flags
    assert not p[21].localizable
    assert all(math.isfinite(v) for k in (20, 21) for v in (p[k].x, p[k].y))
    assert all(p[k].localizable for k in range(1, 9))
