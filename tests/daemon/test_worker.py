"""The estimator worker process: one BLAS thread unless the environment says otherwise."""

from __future__ import annotations

import os

import pytest

from snapd.daemon.worker import WORKER_BLAS_THREADS, Tracker


def _worker_env(name: str) -> str | None:
    executor = Tracker._new_executor()
    try:
        return executor.submit(os.getenv, name).result(timeout=60)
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
