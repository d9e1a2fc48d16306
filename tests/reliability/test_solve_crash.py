"""Regression: a calibration the API accepts (c = 100000 dB puts every distance at infinity) made
the batch solve raise numpy's LinAlgError, which killed the round task: the round stayed
``running`` for ever. Found by schemathesis (PUT /api/v1/calibration, then POST /api/v1/rounds).
Now the round ends ``failed`` (``solve_failed``) and the next one runs."""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.reliability.daemon import DaemonProcess
from tests.timeouts import scaled

pytestmark = pytest.mark.slow

SIM_URL = "sim://paper-exp1?time_scale=20&seed=3"
# Still accepted (within every bound, a's sign right for dBm), still absurd: 100,000 dBm at 1 m.
HOSTILE = {"unit": "dbm", "a": -23.0, "b": 1.0, "c": 100000.0, "sigma_db": 3.9, "nodes": {}}


async def test_a_solve_that_crashes_fails_the_round_and_the_next_one_runs(tmp_path: Path) -> None:
    daemon = DaemonProcess(tmp_path, ["--serial", SIM_URL])
    try:
        await daemon.start()
        await daemon.wait_for("/api/v1/nodes", lambda b: len(b["nodes"]) == 5)
        status, cal = await daemon.get("/api/v1/calibration")
        assert status == 200
        assert daemon.session is not None
        async with daemon.session.put(daemon.base + "/api/v1/calibration", json={**cal, **HOSTILE}) as r:
            assert r.status == 200, await r.text()
        started = await daemon.start_round(3)
        ended = await daemon.wait_round(started["id"], timeout_s=scaled(60))
        assert (ended["state"], ended["reason"]) == ("failed", "solve_failed")
        async with daemon.session.put(daemon.base + "/api/v1/calibration", json=cal) as r:
            assert r.status == 200
        again = await daemon.start_round(3)
        assert (await daemon.wait_round(again["id"], timeout_s=scaled(60)))["state"] == "complete"
    finally:
        await daemon.close()
