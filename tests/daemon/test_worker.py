"""The estimator worker process: one BLAS thread unless the environment says otherwise; a round's
solve served as ``snapd locate`` writes it."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest

from snapd.config import EstimatorSettings
from snapd.daemon.worker import WORKER_BLAS_THREADS, Tracker, recursive_options
from snapd.domain import CalibrationOrigin, CalibrationSource, Positions, Sample
from snapd.estimator import Calibration, RecursiveEstimator, locate
from snapd.estimator.synthetic import random_layout, simulate
from snapd.formats import from_estimate, positions_to_dict
from tests.timeouts import scaled


def _worker_env(name: str) -> str | None:
    executor = Tracker._new_executor()
    try:
        return executor.submit(os.getenv, name).result(timeout=scaled(60))
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def test_the_worker_runs_its_blas_on_one_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    for name in WORKER_BLAS_THREADS:
        monkeypatch.delenv(name, raising=False)
    assert _worker_env("OPENBLAS_NUM_THREADS") == "1"
    assert _worker_env("OMP_NUM_THREADS") == "1"


def test_a_thread_count_the_user_set_is_kept(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
    assert _worker_env("OPENBLAS_NUM_THREADS") == "2"


def _rounded(value: Any) -> Any:
    """``value`` with floats to 9 significant digits (the worker's BLAS may sum in another order)."""
    if isinstance(value, float):
        return float(f"{value:.9g}")
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    return value


def _samples(seed: int) -> list[Sample]:
    rng = np.random.default_rng(seed)
    truth = random_layout(6, 10.0, rng)
    meas = simulate(truth, a=-25.0, c=-40.0, sigma_db=2.0, rng=rng, samples=3)
    ids = meas.node_ids
    return [
        Sample(tx=int(ids[t]), rx=int(ids[r]), rssi=float(v), round=1, seq=k, t=float(k))
        for k, (t, r, v) in enumerate(zip(meas.tx, meas.rx, meas.rssi, strict=True))
    ]


async def test_a_round_s_solve_is_served_with_its_calibration_and_says_when_the_scale_is_unknown() -> None:
    samples = _samples(3)
    origin = CalibrationOrigin(CalibrationSource.DEFAULT)
    tracker = Tracker(Calibration(), {}, EstimatorSettings(), origin=lambda: origin)
    try:
        served = await tracker.solve(4, samples)
        # Exactly what snapd locate's path gives for the same samples and calibration.
        offline = from_estimate(
            locate(samples, Calibration(), options=EstimatorSettings().locate_options()),
            stage="final",
            calibration=Calibration(),
            origin=origin,
            round_id=4,
            updated_at=served.updated_at,
        )
        assert _rounded(positions_to_dict(served)) == _rounded(positions_to_dict(offline))
        assert served.scale_known is False
        assert served.calibration_origin == origin
        # A calibration handed over: the scale is known, and the positions say where it came from.
        handed = CalibrationOrigin(CalibrationSource.HANDED, "cal.toml")
        origin = handed
        tracker.use(calibration=Calibration(a=-25.0, c=-40.0, sigma_db=2.0))
        served = await tracker.solve(5, samples)
        assert served.scale_known
        assert served.calibration_origin == handed
        assert served.calibration is not None
        assert served.calibration["a"] == -25.0
    finally:
        await tracker.close()


async def test_reports_that_come_while_an_update_runs_go_to_the_worker_together_with_the_same_estimate() -> (
    None
):
    samples = _samples(5)
    reports = [samples[k : k + 3] for k in range(0, len(samples), 3)]
    calibration = Calibration(a=-25.0, c=-40.0, sigma_db=2.0)
    settings = EstimatorSettings()
    tracker = Tracker(calibration, {}, settings)
    served: list[Positions] = []
    try:
        for report in reports:  # all at once, as a line faster than the worker delivers them
            tracker.feed(1, report, served.append)
        await tracker.solve(1, samples)  # after every update fed before it
    finally:
        await tracker.close()
    # The first report went alone; the others waited for it and went in one job (the solve
    # sends what still waits before itself), so the positions were computed twice, not 30 times.
    assert tracker.reports_fed == len(reports)
    assert tracker.reports_batched == len(reports) - 1
    assert 1 <= len(served) <= 2
    assert served[-1].stage == "streaming"
    # The estimate is the one of every report applied one by one.
    one_by_one = RecursiveEstimator(calibration, options=recursive_options(settings))
    for report in reports:
        one_by_one.update(report, t=report[-1].t)
    expected = one_by_one.positions().xy()
    got = {n.id: (n.x, n.y) for n in served[-1].nodes}
    assert set(got) == set(expected)
    for node, xy in expected.items():
        assert got[node] == pytest.approx(xy, abs=1e-9)


async def test_a_report_the_estimator_refuses_is_counted_and_logged_and_the_others_still_apply(
    caplog: pytest.LogCaptureFixture,
) -> None:
    samples = _samples(6)
    reports = [samples[k : k + 3] for k in range(0, len(samples), 3)]
    bad = [Sample(tx=1, rx=1, rssi=-50.0, round=1, seq=10_000, t=999.0)]  # a sensor hearing itself
    tracker = Tracker(Calibration(a=-25.0, c=-40.0, sigma_db=2.0), {}, EstimatorSettings())
    served: list[Positions] = []
    try:
        for report in [*reports[:5], bad, *reports[5:]]:
            tracker.feed(1, report, served.append)
        await tracker.solve(1, samples)
    finally:
        await tracker.close()
    assert tracker.failures == 1
    assert "streaming update failed" in caplog.text
    assert served
    assert len(served[-1].nodes) == 6
