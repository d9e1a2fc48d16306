"""SNAPD_TEST_TIMEOUT_SCALE stretches the tests' deadlines, pytest's per-test timeout included."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tests.timeouts import TIMEOUT_SCALE, scaled


def test_scaled_multiplies_by_the_setting() -> None:
    assert scaled(10.0) == pytest.approx(10.0 * TIMEOUT_SCALE)


def _python(code: str, scale: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SNAPD_TEST_TIMEOUT_SCALE": scale}
    return subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        env=env,
        timeout=scaled(120),
        check=False,
    )


def test_the_setting_is_read_and_checked() -> None:
    assert _python("from tests.timeouts import scaled; print(scaled(10))", "3").stdout.strip() == "30.0"
    bad = _python("import tests.timeouts", "fast")
    assert bad.returncode != 0
    assert "SNAPD_TEST_TIMEOUT_SCALE='fast': not a number" in bad.stderr


def test_pytests_own_timeout_follows_it() -> None:
    code = (
        "import sys, pytest\n"
        "class P:\n"
        "    def pytest_collection_finish(self, session):\n"
        "        print('timeout', session.config.option.timeout)\n"
        "sys.exit(pytest.main(['-q', '--co', '-p', 'no:cacheprovider', 'tests/test_timeouts.py'], plugins=[P()]))\n"
    )
    out = _python(code, "2.5").stdout
    assert "timeout 300.0" in out, out  # pyproject's 120 s, times 2.5
