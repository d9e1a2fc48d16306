"""Shared test settings: seeded, derandomized hypothesis; every deadline stretched by one setting
(SNAPD_TEST_TIMEOUT_SCALE, ``tests/timeouts.py``): pytest's per-test timeout, the timeout marks,
and the reliability harness's waits on the real daemon."""

from __future__ import annotations

import os

# One BLAS thread, set before anything imports numpy: on a busy 2-core machine OpenBLAS's threads
# wait for each other's cores, and an estimator test of a few CPU-seconds took over two minutes
# (tests/estimator/test_shadowing.py: 123 s against 51 s at load 11). The daemon's estimator
# worker runs with one thread for the same reason (snapd/daemon/worker.py). A user's choice stands.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from benchmarks.reliability.daemon import DaemonProcess  # noqa: E402
from tests.timeouts import TIMEOUT_SCALE  # noqa: E402

settings.register_profile(
    "snapd",
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    max_examples=200,
)
settings.load_profile("snapd")

DaemonProcess.timeout_scale = TIMEOUT_SCALE


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    # pyproject's `timeout` (pytest-timeout), unless one was given on the command line.
    if TIMEOUT_SCALE != 1.0 and config.getoption("timeout", None) is None:
        ini = config.getini("timeout")
        if ini:
            config.option.timeout = float(ini) * TIMEOUT_SCALE


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    if TIMEOUT_SCALE == 1.0:
        return
    for item in items:
        marker = item.get_closest_marker("timeout")
        if marker is not None and marker.args:
            item.add_marker(pytest.mark.timeout(float(marker.args[0]) * TIMEOUT_SCALE), append=False)
