"""Shared test settings: seeded, derandomized hypothesis; every deadline stretched by one setting
(SNAPD_TEST_TIMEOUT_SCALE, ``tests/timeouts.py``): pytest's per-test timeout, the timeout marks,
and the reliability harness's waits on the real daemon."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

from benchmarks.reliability.daemon import DaemonProcess
from tests.timeouts import TIMEOUT_SCALE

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
