"""Offsets are in dB whatever the readings' unit: their prior, the ``biased`` test and their report
(a CC1000's ADC counts fall 6.65 per dB of power at the nominal 3 V)."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, Measurements, Positions, locate
from snapd.estimator.calibration import dbm_to_adc, units_per_db
from snapd.estimator.synthetic import random_layout, simulate

DBM = Calibration(a=-23.0, c=-40.0, sigma_db=2.0)
U = units_per_db("adc")
ADC = Calibration(unit="adc", a=DBM.a * U, c=dbm_to_adc(DBM.c, 3000.0), sigma_db=DBM.sigma_db * abs(U))
OPTIONS = LocateOptions(offsets="on", bidirectional="separate")


def _network(
    n: int, bias_db: float, sigma_db: float, seed: int
) -> tuple[np.ndarray, Measurements, Measurements]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 8.0, rng)
    bias = np.zeros(n)
    bias[n - 1] = bias_db
    dbm = simulate(truth, a=DBM.a, c=DBM.c, sigma_db=sigma_db, rng=rng, tx_offset_db=bias)
    counts = np.array([dbm_to_adc(float(v), 3000.0) for v in dbm.rssi])
    adc = Measurements(dbm.node_ids, dbm.tx, dbm.rx, counts, "adc")
    return truth, dbm, adc


def _xy(p: Positions) -> np.ndarray:
    return np.array([[n.x, n.y] for n in p.nodes])


def test_counts_per_db() -> None:
    assert units_per_db("dbm") == 1.0
    # 1 dB hotter is 1024 / (3 V * 51.3 dB/V) counts fewer.
    assert pytest.approx(dbm_to_adc(-60.0, 3000.0) - dbm_to_adc(-61.0, 3000.0)) == U
    assert pytest.approx(-6.654, abs=1e-3) == U


def test_the_same_network_in_adc_counts_and_in_dbm_gives_the_same_offsets_in_db() -> None:
    _, dbm, adc = _network(6, 6.0, 2.0, seed=3)
    a = locate(dbm, DBM, options=OPTIONS)
    b = locate(adc, ADC, options=OPTIONS)
    np.testing.assert_allclose(_xy(b), _xy(a), atol=1e-5)
    for na, nb in zip(a.nodes, b.nodes, strict=True):
        assert nb.tx_offset_db == pytest.approx(na.tx_offset_db, abs=1e-5)
        assert nb.rx_offset_db == pytest.approx(na.rx_offset_db, abs=1e-5)
        assert nb.tx_offset_std_db == pytest.approx(na.tx_offset_std_db, rel=1e-5)
        assert nb.flags == na.flags


def test_a_hot_transmitter_read_in_adc_counts_is_reported_and_flagged_in_db() -> None:
    _, _, adc = _network(6, 8.0, 0.3, seed=4)
    p = locate(adc, ADC, options=OPTIONS)
    hot = p.by_id()[6]
    # In dB and hot (in counts it would be about -53; under a prior of 4 counts, near 0). With six
    # sensors the prior trades a part of it against the geometry (about 6 dB of the 8 here).
    assert hot.tx_offset_db is not None
    assert 4.0 < hot.tx_offset_db < 9.0
    assert hot.tx_offset_std_db is not None
    assert 0.0 < hot.tx_offset_std_db < 3.0
    assert "biased" in hot.flags
    assert not any("biased" in n.flags for n in p.nodes if n.id != 6)


def test_five_sensors_by_default_flag_the_hot_transmitter_and_keep_the_plain_layout() -> None:
    # Five sensors are too few to estimate offsets with the positions ("auto" leaves them out);
    # the offsets model is still solved for the flag, with the directions apart.
    _, _, adc = _network(5, 8.0, 1.0, seed=1)
    p = locate(adc, ADC)
    plain = locate(adc, ADC, options=LocateOptions(offsets="off"))
    assert p.info["offsets"] is False
    assert p.info["offsets_diagnostic"] is True
    np.testing.assert_allclose(_xy(p), _xy(plain), atol=1e-9)
    hot = p.by_id()[5]
    assert "biased" in hot.flags
    assert hot.tx_offset_db is not None
    assert 4.0 < hot.tx_offset_db < 9.0
    assert hot.tx_offset_std_db is not None
    assert 0.0 < hot.tx_offset_std_db < 3.0
    assert not any("biased" in n.flags for n in p.nodes if n.id != 5)
    assert all(n.offset_db is None for n in plain.nodes)


def test_the_served_positions_carry_the_flag_its_offsets_and_a_reason_naming_them() -> None:
    from snapd.domain import CalibrationOrigin
    from snapd.formats import from_estimate, positions_to_dict

    _, _, adc = _network(5, 8.0, 1.0, seed=1)
    served = from_estimate(locate(adc, ADC), stage="final", calibration=ADC, origin=CalibrationOrigin())
    doc = positions_to_dict(served)
    node = next(n for n in doc["nodes"] if n["id"] == 5)
    assert "biased" in node["flags"]
    offsets = node["offsets"]
    assert 4.0 < offsets["tx_db"] < 9.0
    assert 0.0 < offsets["tx_std_db"] < 3.0
    reason = node["flag_reasons"]["biased"]
    assert f"transmits {offsets['tx_db']:+.1f} dB (std {offsets['tx_std_db']:.1f} dB)" in reason


def _asymmetric(meas: Measurements, sigma_db: float, seed: int) -> Measurements:
    """``meas`` with a static error of its own on each direction of each link (in dBm)."""
    rng = np.random.default_rng(seed)
    n = meas.n_nodes
    per_link = rng.normal(0.0, sigma_db, n * n)
    rssi = meas.rssi + per_link[meas.tx * n + meas.rx]
    return Measurements(meas.node_ids, meas.tx, meas.rx, rssi, meas.unit)


def test_the_two_directions_difference_gives_transmit_minus_receive_without_the_layout() -> None:
    from snapd.estimator import trust
    from snapd.estimator.bidirectional import links_for

    _, dbm, _ = _network(6, 8.0, 4.0, seed=7)  # heavy shadowing: shared by both directions
    u, std = trust.asymmetry(links_for(_asymmetric(dbm, 0.5, seed=8), "separate"))
    assert u[5] == pytest.approx(8.0, abs=1.5)
    assert np.all(np.abs(u[:5]) < 1.5)
    assert np.all((std > 0.05) & (std < 1.0))


def test_five_sensors_under_heavy_shadowing_still_flag_the_hot_transmitter() -> None:
    # 4 dB of shadowing over 4 links per direction: the offsets' own std (about 2 dB) cannot tell
    # a 6 dB bias; the two directions' difference can.
    flagged = 0
    for seed in range(5):
        _, dbm, _ = _network(5, 6.0, 4.0, seed=20 + seed)
        p = locate(_asymmetric(dbm, 0.5, seed=40 + seed), DBM)
        flagged += int("biased" in p.by_id()[5].flags)
        assert not any("biased" in n.flags for n in p.nodes if n.id != 5)
    assert flagged == 5
