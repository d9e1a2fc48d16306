"""The temporal statistics of the radio model, fitted to the real Mica2 traces (when present)."""

from __future__ import annotations

import numpy as np
import pytest

from snapd.sim import load_scenario
from snapd.sim.radio import RadioChannel, RadioParams
from snapd.sim.traces import DB_PER_COUNT, SAMPLE_PERIOD_S, TRACE_PATH, fit_traces, load_traces


def _synthetic(
    fast_db: float, fast_tau: float, slow_db: float, slow_tau: float, samples: int = 3000
) -> np.ndarray:
    params = RadioParams(fading_db=fast_db, fading_tau_s=fast_tau, drift_db=slow_db, drift_tau_s=slow_tau)
    links = 20
    ch = RadioChannel(params, links + 1, np.random.default_rng(8), np.zeros(links + 1))
    t = np.tile(np.arange(samples) * SAMPLE_PERIOD_S, (links, 1))
    fading = ch.fading(0, np.arange(1, links + 1), t)
    return np.rint(100.0 + fading / DB_PER_COUNT)


def test_the_fit_recovers_a_known_two_speed_process() -> None:
    # A long record: over a short one, removing each link's own mean biases the correlation times
    # low by about tau / T (the umich traces, 1600 s against a 141 s drift, are short in that sense).
    fit = fit_traces(_synthetic(2.0, 6.0, 3.0, 120.0, samples=20_000), max_lag=600)
    assert fit.fast_tau_s == pytest.approx(6.0, rel=0.3)
    assert fit.slow_tau_s == pytest.approx(120.0, rel=0.4)
    assert fit.fast_weight == pytest.approx(4.0 / 13.0, abs=0.1)
    assert fit.loss_fraction == 0.0


def test_the_fit_counts_bursts_of_loss() -> None:
    data = _synthetic(2.0, 6.0, 0.5, 120.0)
    data[:, 1000:1004] = 0  # one burst of 4 lost samples per link
    data[:, 2000:2002] = 0  # and one of 2
    fit = fit_traces(data, max_lag=200)
    assert fit.mean_loss_burst == pytest.approx(3.0)
    assert fit.loss_fraction == pytest.approx(6 / 3000, rel=0.01)


@pytest.mark.skipif(not TRACE_PATH.exists(), reason=f"the umich Mica2 traces are not at {TRACE_PATH}")
def test_the_scenarios_carry_the_time_constants_of_the_real_traces() -> None:
    fit = fit_traces(load_traces())
    assert fit.links == 182
    assert 3.0 < fit.spread_db < 8.0
    assert 3.0 < fit.fast_tau_s < 30.0
    assert 60.0 < fit.slow_tau_s < 400.0
    for name in ("paper-exp1", "paper-exp2", "office", "hall", "mobile"):
        radio = load_scenario(name).radio
        assert radio.fading_tau_s == pytest.approx(fit.fast_tau_s, rel=0.05)
        assert radio.drift_tau_s == pytest.approx(fit.slow_tau_s, rel=0.05)
    # The busy office uses the traces' own spreads (a lab with people walking about).
    office = load_scenario("office").radio
    assert office.fading_db == pytest.approx(fit.fast_db, abs=0.1)
    assert office.drift_db == pytest.approx(fit.slow_db, abs=0.1)
