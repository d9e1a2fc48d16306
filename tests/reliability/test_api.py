"""The HTTP API of real daemons: schemathesis (small budget) finds no 5xx and no response that
breaks the schema; every state-changing operation needs the token; oversized bodies get 413;
slow clients do not hold up others."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.reliability import api

pytestmark = pytest.mark.slow


async def test_the_api_against_hostile_clients(tmp_path: Path) -> None:
    report = await api.run_api(
        tmp_path, examples=2, slow=20, hold_s=2.0, phases="coverage,fuzzing", one_daemon=True
    )
    assert report.problems() == []
    assert report.schemathesis is not None
    assert report.schemathesis.cases > 50
    # Every state-changing route of the API is in the spec, so none escapes the check.
    assert {"POST /api/v1/rounds", "POST /api/v1/rounds/1/stop", "PUT /api/v1/calibration"} <= set(
        report.unauthorized
    )
    assert set(report.oversized.values()) == {413}
    assert report.slow is not None
    assert report.slow.requests > 0
