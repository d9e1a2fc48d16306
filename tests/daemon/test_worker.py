"""The estimator worker process: one BLAS thread unless the environment says otherwise; a round's
solve served as ``snapd locate`` writes it."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest

from snapd.config import EstimatorSettings
from snapd.daemon.worker import WORKER_BLAS_THREADS, Tracker
from snapd.domain import CalibrationOrigin, CalibrationSource, Sample
from snapd.estimator import Calibration, locate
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
