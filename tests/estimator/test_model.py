"""The measurement container and the RSS-domain model: values, Jacobian, bad input."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from snapd.domain import Sample
from snapd.estimator import Calibration, MeasurementError, Measurements, NodeCalibration, dbm_to_adc
from snapd.estimator.model import group_links, link_channel, predict_rssi, rssi_jacobian


@dataclass
class _Reading:
    tx: int
    rx: int
    rssi: float
    kind: str = "dbm"
    battery_mv: int | None = None


def _network(seed: int, n: int = 6) -> tuple[np.ndarray, Measurements]:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(0, 10, size=(n, 2))
    tx, rx = np.nonzero(~np.eye(n, dtype=bool))
    s = -40.0 - 20.0 * np.log10(np.hypot(*(pos[tx] - pos[rx]).T)) + rng.normal(0, 1, tx.shape)
    return pos, Measurements.from_arrays(tx + 1, rx + 1, s)


def test_from_samples_accepts_any_sample_like_and_files_sample() -> None:
    m = Measurements.from_samples([_Reading(3, 1, -50.0), Sample(tx=1, rx=3, rssi=-52.0)])
    assert m.node_ids.tolist() == [1, 3]
    assert m.tx.tolist() == [1, 0]
    assert m.rssi.tolist() == [-50.0, -52.0]


def test_adc_readings_become_dbm_with_the_battery_voltage() -> None:
    adc = dbm_to_adc(-60.0, 3000)
    m = Measurements.from_samples([_Reading(1, 2, adc, "adc", 3000)], Calibration(unit="dbm"))
    assert m.rssi[0] == pytest.approx(-60.0)
    with pytest.raises(MeasurementError, match="battery_mv"):
        Measurements.from_samples([_Reading(1, 2, adc, "adc", None)], Calibration(unit="dbm"))
    # An ADC calibration keeps ADC readings as they are.
    m = Measurements.from_samples([_Reading(1, 2, 300.0, "adc")], Calibration(unit="adc"))
    assert m.rssi[0] == 300.0
    assert m.unit == "adc"


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_rssi_is_a_clear_error(bad: float) -> None:
    with pytest.raises(MeasurementError, match="not a finite number"):
        Measurements.from_samples([_Reading(1, 2, -50.0), _Reading(2, 1, bad)])
    with pytest.raises(MeasurementError, match="not a finite number"):
        Measurements.from_arrays([1], [2], [bad])


def test_self_measurement_and_unknown_kind_are_errors() -> None:
    with pytest.raises(MeasurementError, match="cannot measure itself"):
        Measurements.from_samples([_Reading(2, 2, -50.0)])
    with pytest.raises(MeasurementError, match="kind"):
        Measurements.from_samples([_Reading(1, 2, -50.0, "volts", 3000)])


def test_exact_repeats_with_a_seq_are_dropped_and_counted() -> None:
    rows = [
        Sample(1, 2, -50.0, seq=7, round=1),
        Sample(1, 2, -50.0, seq=7, round=1),
        Sample(1, 2, -51.0, seq=8),
    ]
    m = Measurements.from_samples(rows)
    assert m.duplicates == 1
    assert m.rssi.tolist() == [-50.0, -51.0]


def test_the_same_link_and_seq_in_two_sweeps_of_a_round_are_two_samples() -> None:
    # A->B is measured when A is active and again when B is: same round, same seq, other time.
    rows = [
        Sample(5, 4, -60.0, seq=2, round=6, t=100.0),
        Sample(5, 4, -61.0, seq=2, round=6, t=130.0),
        Sample(5, 4, -61.0, seq=2, round=6, t=130.0),  # delivered twice
    ]
    m = Measurements.from_samples(rows)
    assert m.duplicates == 1
    assert m.rssi.tolist() == [-60.0, -61.0]


def test_unknown_node_id_is_named() -> None:
    _, m = _network(1)
    with pytest.raises(MeasurementError, match="sensor 99 is unknown"):
        m.index_of(99)
    assert m.index_of(m.node_ids[2]) == 2


def test_declared_node_without_samples_is_kept() -> None:
    m = Measurements.from_arrays([1], [2], [-50.0], nodes=[7])
    assert m.node_ids.tolist() == [1, 2, 7]


def test_group_links_means_counts_and_spread() -> None:
    m = Measurements.from_arrays([1, 1, 1, 2, 2], [2, 2, 2, 1, 3], [-50.0, -52.0, -54.0, -60.0, -70.0])
    directed = group_links(m.n_nodes, m.tx, m.rx, m.rssi)
    assert directed.size == 3
    assert directed.mean.tolist() == [-52.0, -60.0, -70.0]
    assert directed.count.tolist() == [3, 1, 1]
    assert directed.spread.tolist() == [4.0, 0.0, 0.0]
    assert directed.pooled_fast_variance() == pytest.approx(4.0)
    pooled = group_links(m.n_nodes, m.tx, m.rx, m.rssi, symmetric=True)
    assert pooled.size == 2
    assert pooled.mean[0] == pytest.approx(-54.0)
    assert pooled.symmetric.all()
    assert pooled.degree().tolist() == [1, 2, 1]


def test_prediction_is_eq1_with_per_sensor_calibration_and_offsets() -> None:
    cal = Calibration(a=-20.0, b=2.0, c=-40.0, nodes={2: NodeCalibration(c=-45.0, tx_offset_db=3.0)})
    m = Measurements.from_arrays([1, 2], [2, 1], [0.0, 0.0])
    links = group_links(m.n_nodes, m.tx, m.rx, m.rssi)
    ch = link_channel(links, cal, m.node_ids)
    pos = np.array([[0.0, 0.0], [3.0, 4.0]])
    s = predict_rssi(pos, links, ch)
    # 1 -> 2 measured BY sensor 2 (c = -45); 2 -> 1 transmitted by sensor 2 (+3 dB).
    assert s[0] == pytest.approx(-20.0 * math.log10(2.0 * 5.0) - 45.0)
    assert s[1] == pytest.approx(-20.0 * math.log10(2.0 * 5.0) - 40.0 + 3.0)
    t = np.array([1.0, 2.0])
    r = np.array([0.5, -0.25])
    s2 = predict_rssi(pos, links, ch, t, r)
    assert s2 - s == pytest.approx([1.0 - 0.25, 2.0 + 0.5])


def test_a_zero_calibration_is_rejected() -> None:
    m = Measurements.from_arrays([1], [2], [-50.0])
    links = group_links(m.n_nodes, m.tx, m.rx, m.rssi)
    with pytest.raises(MeasurementError, match="a = 0"):
        link_channel(links, Calibration(a=0.0), m.node_ids)


@pytest.mark.parametrize("symmetric", [False, True])
def test_jacobian_matches_finite_differences(symmetric: bool) -> None:
    pos, m = _network(3)
    links = group_links(m.n_nodes, m.tx, m.rx, m.rssi, symmetric=symmetric)
    ch = link_channel(links, Calibration(a=-23.0, c=-38.0), m.node_ids)
    rng = np.random.default_rng(4)
    t, r = rng.normal(0, 2, m.n_nodes), rng.normal(0, 2, m.n_nodes)
    J = rssi_jacobian(pos, links, ch, with_offsets=True).toarray()
    assert J.shape == (links.size, 4 * m.n_nodes)
    state = np.concatenate([pos.reshape(-1), t, r])
    n = m.n_nodes

    def f(v: np.ndarray) -> np.ndarray:
        return predict_rssi(v[: 2 * n].reshape(n, 2), links, ch, v[2 * n : 3 * n], v[3 * n :])

    h = 1e-6
    numeric = np.column_stack([(f(state + h * e) - f(state - h * e)) / (2 * h) for e in np.eye(state.size)])
    np.testing.assert_allclose(J, numeric, atol=1e-6)
    assert (rssi_jacobian(pos, links, ch).getnnz(axis=1) == 4).all()


def test_coincident_nodes_stay_finite() -> None:
    m = Measurements.from_arrays([1], [2], [-50.0])
    links = group_links(m.n_nodes, m.tx, m.rx, m.rssi)
    ch = link_channel(links, Calibration(), m.node_ids)
    pos = np.zeros((2, 2))
    assert np.isfinite(predict_rssi(pos, links, ch)).all()
    assert np.isfinite(rssi_jacobian(pos, links, ch).toarray()).all()
