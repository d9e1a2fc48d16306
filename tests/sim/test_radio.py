"""The radio model: calibration fits recover P0 and n_p, shadowing, fading and loss statistics."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pytest

from snapd.domain import Sample
from snapd.estimator import adc_to_dbm, fit_path_loss
from snapd.sim import load_scenario
from snapd.sim.offline import calibration_layout, calibration_session, round_samples
from snapd.sim.radio import (
    BurstLoss,
    RadioChannel,
    RadioParams,
    Wall,
    pa_output_dbm,
    quantize,
    receive_probability,
    wall_loss_db,
)
from snapd.sim.scenario import NodeSpec, Scenario


def _link_means(
    samples: Sequence[Sample], positions: dict[int, tuple[float, float]], skip_tx: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    by_link: dict[tuple[int, int], list[float]] = {}
    for s in samples:
        if s.tx == skip_tx:
            continue
        if s.kind == "adc":
            assert s.battery_mv is not None  # the simulator reports the battery with every ADC sample
            dbm = adc_to_dbm(s.rssi, s.battery_mv)
        else:
            dbm = s.rssi
        by_link.setdefault((s.tx, s.rx), []).append(dbm)
    d = np.array([math.dist(positions[tx], positions[rx]) for tx, rx in by_link])
    mean = np.array([np.mean(v) for v in by_link.values()])
    return d, mean


def _grid_scenario(base: Scenario, count: int, spacing: float) -> Scenario:
    side = math.ceil(math.sqrt(count))
    nodes = tuple(
        NodeSpec(id=k + 1, x=(k % side) * spacing + 0.3 * (k // side % 2), y=(k // side) * spacing)
        for k in range(count)
    )
    radio = dataclasses.replace(base.radio, walls=())
    return dataclasses.replace(base, nodes=nodes, faults=(), radio=radio, relay=1)


@pytest.mark.parametrize("name", ["paper-exp1", "paper-exp2", "office", "mobile", "hall"])
def test_calibration_sessions_recover_p0_and_np(name: str) -> None:
    sc = load_scenario(name)
    sc = dataclasses.replace(sc, radio=dataclasses.replace(sc.radio, walls=()))
    exponents, p0s = [], []
    # One session of 5-8 sensors has a standard error of 1.5-3 dB on P0 (its few links share
    # their sensors' offsets); the mean of eight independent sessions is within 2 dB.
    for seed in range(8):
        samples, rows = calibration_session(sc, polls=5, seed=seed)
        positions = {r.id: (r.x, r.y) for r in rows}
        # The paper's sensor 5 is biased on purpose and its calibration does not know it.
        d, mean = _link_means(samples, positions, skip_tx=5 if name.startswith("paper") else None)
        fit = fit_path_loss(d, mean, unit="dbm", robust=False)
        exponents.append(fit.path_loss_exponent)
        p0s.append(fit.c)
    assert np.mean(exponents) == pytest.approx(sc.radio.n_p, abs=0.25)
    assert np.mean(p0s) == pytest.approx(sc.radio.p0_dbm, abs=2.0)


def test_the_scenario_calibration_matches_its_radio() -> None:
    for name in ("paper-exp1", "paper-exp2"):
        sc = load_scenario(name)
        cal = sc.calibration
        k = -1024 / (51.3 * 3.0)  # ADC counts per dB at the nominal 3000 mV
        assert cal.a == pytest.approx(k * -10 * sc.radio.n_p, rel=1e-3)
        assert adc_to_dbm(cal.c, 3000) == pytest.approx(sc.radio.p0_dbm, abs=0.01)
    for name in ("office", "mobile", "hall", "field"):
        sc = load_scenario(name)
        assert sc.calibration.a == pytest.approx(-10 * sc.radio.n_p)
        assert sc.calibration.c == pytest.approx(sc.radio.p0_dbm)
        assert sc.calibration.sigma_db == pytest.approx(sc.radio.static_sigma_db, abs=0.01)


def test_calibration_pairs_are_all_at_different_known_distances() -> None:
    layout = calibration_layout(load_scenario("paper-exp1"), longest_m=11.0)
    xs = [n.x for n in layout.nodes]
    gaps = [abs(a - b) for k, a in enumerate(xs) for b in xs[k + 1 :]]
    assert len(set(np.round(gaps, 6))) == len(gaps)
    assert max(gaps) == pytest.approx(11.0)


def test_static_shadowing_is_mostly_symmetric_with_a_smaller_asymmetric_part() -> None:
    params = RadioParams(shadowing_db=4.0, asymmetry_db=1.5)
    ch = RadioChannel(params, 120, np.random.default_rng(1), np.zeros(120))
    s = ch.shadow
    iu = np.triu_indices(120, 1)
    sym = ((s + s.T) / 2)[iu]
    anti = ((s - s.T) / 2)[iu]
    assert sym.std() == pytest.approx(math.sqrt(4.0**2 + 1.5**2 / 2), rel=0.05)
    assert anti.std() == pytest.approx(1.5 / math.sqrt(2), rel=0.05)


def test_residual_spread_of_a_round_matches_the_scenario() -> None:
    base = load_scenario("mobile")
    sc = _grid_scenario(base, 36, 1.5)
    samples = round_samples(sc, polls=5, seed=4)
    positions = {n.id: (n.x, n.y) for n in sc.nodes}
    d, mean = _link_means(samples, positions)
    resid = mean - (sc.radio.p0_dbm - 10 * sc.radio.n_p * np.log10(d))
    # Within one round a link's mean carries the static part and the (slow) fading of the link.
    expected = math.sqrt(sc.radio.static_sigma_db**2 + sc.radio.fading_db**2)
    assert resid.std() == pytest.approx(expected, rel=0.15)
    assert abs(resid.mean()) < 0.5


def test_fading_is_correlated_over_its_time_constant() -> None:
    params = RadioParams(fading_db=2.0, fading_tau_s=5.0, drift_db=0.0)
    ch = RadioChannel(params, 2, np.random.default_rng(2), np.zeros(2))
    t = np.arange(40_000, dtype=np.float64)[None, :] * 0.5
    x = ch.fading(0, np.array([1]), t)[0]
    assert x.std() == pytest.approx(2.0, rel=0.08)
    lag = 10  # 5 s
    rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1.0), abs=0.05)
    assert np.corrcoef(x[:-1], x[1:])[0, 1] == pytest.approx(math.exp(-0.1), abs=0.02)


def test_the_link_fades_the_same_in_both_directions() -> None:
    params = RadioParams(fading_db=3.0, drift_db=0.0)
    ch = RadioChannel(params, 3, np.random.default_rng(3), np.zeros(3))
    a = ch.fading(0, np.array([1]), np.array([[1.0]]))[0, 0]
    b = ch.fading(1, np.array([0]), np.array([[1.0]]))[0, 0]
    assert a == b


def test_loss_grows_as_the_margin_shrinks() -> None:
    params = RadioParams(sensitivity_dbm=-98.0, loss_width_db=1.5)
    ch = RadioChannel(params, 2, np.random.default_rng(4), np.zeros(2))
    rates = []
    for margin in (-6.0, -2.0, 0.0, 2.0, 6.0):
        got = ch.received(np.full(20_000, -98.0 + margin))
        rates.append(got.mean())
    assert rates == sorted(rates)
    assert rates[0] < 0.03
    assert rates[2] == pytest.approx(0.5, abs=0.02)
    assert rates[4] > 0.97
    p = receive_probability(np.array([-98.0 + 2.0]), params)[0]
    assert rates[3] == pytest.approx(p, abs=0.02)


def test_burst_loss_has_the_fraction_and_burst_length_asked_for() -> None:
    loss = BurstLoss(2, prob=0.2, burst=4.0, rng=np.random.default_rng(5))
    lost = loss.step(0, np.array([1]), 50_000)[0]
    assert lost.mean() == pytest.approx(0.2, abs=0.02)
    edges = np.flatnonzero(np.diff(np.concatenate(([0], lost.astype(np.int8), [0]))))
    runs = edges[1::2] - edges[::2]
    assert runs.mean() == pytest.approx(4.0, rel=0.1)


def test_burst_loss_can_hit_one_sensor_only() -> None:
    loss = BurstLoss(4, prob=0.5, burst=2.0, rng=np.random.default_rng(6), only=3)
    lost = loss.step(0, np.array([1, 2, 3]), 2_000)
    assert not lost[0].any()
    assert not lost[1].any()
    assert lost[2].mean() == pytest.approx(0.5, abs=0.05)


def test_adc_readings_depend_on_the_battery_and_rise_as_the_signal_weakens() -> None:
    power = np.array([-60.0, -70.0, -80.0])
    at_3v = quantize(power, "adc", 3000.0)
    at_27v = quantize(power, "adc", 2700.0)
    assert list(at_3v) == sorted(at_3v)
    assert all(at_27v > at_3v)
    for adc, dbm in zip(at_3v, power, strict=True):
        assert adc_to_dbm(float(adc), 3000.0) == pytest.approx(dbm, abs=0.1)
    assert list(quantize(np.array([-70.4, -70.6]), "dbm", 3000.0)) == [-70, -71]
    assert quantize(np.array([-400.0]), "adc", 3000.0)[0] == 1023


def test_walls_attenuate_the_links_that_cross_them() -> None:
    walls = (Wall(5.0, -1.0, 5.0, 1.0, 6.0), Wall(7.0, -1.0, 7.0, 1.0, 4.0))
    p = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 5.0]])
    q = np.array([[10.0, 0.0], [6.0, 0.0], [10.0, 5.0]])
    assert list(wall_loss_db(p, q, walls)) == [10.0, 6.0, 0.0]


def test_transmit_power_settings_are_monotonic() -> None:
    values = [pa_output_dbm(s) for s in (1, 0x0F, 0x40, 0x80, 0xC0, 0xFF)]
    assert values == sorted(values)
    assert pa_output_dbm(0x80) == 0.0
    assert pa_output_dbm(0) == -math.inf


def test_a_biased_sensor_is_heard_louder_by_its_offset() -> None:
    sc = _grid_scenario(load_scenario("mobile"), 16, 2.0)
    from snapd.sim.faults import Biased

    biased = dataclasses.replace(sc, faults=(Biased(node=6, tx_offset_db=8.0),))
    plain = round_samples(sc, polls=5, seed=9)
    loud = round_samples(biased, polls=5, seed=9)

    def mean_from(samples: list, tx: int) -> float:  # type: ignore[type-arg]
        return float(np.mean([s.rssi for s in samples if s.tx == tx]))

    assert mean_from(loud, 6) - mean_from(plain, 6) == pytest.approx(8.0, abs=0.6)
    assert mean_from(loud, 7) == pytest.approx(mean_from(plain, 7), abs=0.6)
