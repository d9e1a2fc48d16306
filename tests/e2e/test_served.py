"""Served equals measured: a real daemon round over ``sim://`` serves the final positions that
``snapd locate`` computes from ``snapd export`` of that round with the same calibration.

Everything real: ``snapd run`` as a process over the embedded simulator's pseudo-terminal, the
store on disk, ``snapd export`` (read-only, while the daemon runs) and ``snapd locate`` as
processes. Two scenarios: the paper's first experiment (ADC readings, 5 sensors, one biased)
and the office (dBm, 12 sensors, one dead).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from snapd.formats import write_calibration_toml
from snapd.sim import load_scenario
from tests.e2e.proc import REPO, running_daemon
from tests.timeouts import scaled

TOLERANCE_M = 1e-6

pytestmark = pytest.mark.timeout(300)


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [sys.executable, "-m", "snapd.cli", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=scaled(180),
    )
    assert done.returncode == 0, done.stderr
    return done


def _close(served: Any, offline: Any, where: str) -> None:
    """Every number within TOLERANCE_M (x, y, cov, bounds, offsets...), everything else equal."""
    if isinstance(served, float) or isinstance(offline, float):
        assert isinstance(served, int | float), where
        assert isinstance(offline, int | float), where
        assert abs(served - offline) <= TOLERANCE_M * max(1.0, abs(offline)), (where, served, offline)
    elif isinstance(served, dict):
        assert isinstance(offline, dict), where
        assert set(served) == set(offline), (where, set(served) ^ set(offline))
        for key in served:
            _close(served[key], offline[key], f"{where}.{key}")
    elif isinstance(served, list):
        assert isinstance(offline, list), where
        assert len(served) == len(offline), where
        for k, (a, b) in enumerate(zip(served, offline, strict=True)):
            _close(a, b, f"{where}[{k}]")
    else:
        assert served == offline, (where, served, offline)


@pytest.mark.parametrize(
    ("scenario", "polls", "solver"),
    [("paper-exp1", 10, ()), ("office", 5, ()), ("office", 5, ("--calibrate", "on"))],
)
async def test_a_rounds_final_positions_are_snapd_locate_on_its_export(
    tmp_path: Path, scenario: str, polls: int, solver: tuple[str, ...]
) -> None:
    """With ``--calibrate on`` (self-calibration) both serve the same refined calibration."""
    url = f"sim://{scenario}?time_scale=40&seed=3"
    calibration = tmp_path / "cal.toml"
    write_calibration_toml(calibration, load_scenario(scenario).calibration)
    async with running_daemon(
        tmp_path, "--serial", url, "--calibration", str(calibration), *solver
    ) as daemon:
        expected = len(load_scenario(scenario).node_ids)
        await daemon.wait_for(
            "/api/v1/nodes", lambda b: len(b["nodes"]) >= expected - 1, timeout_s=scaled(60)
        )
        status, started = await daemon.post("/api/v1/rounds", {"polls": polls})
        assert status == 202, started
        round_path = f"/api/v1/rounds/{started['id']}"
        ended = await daemon.wait_for(
            round_path, lambda r: r["state"] in ("complete", "stopped", "failed"), timeout_s=scaled(240)
        )
        assert ended["state"] == "complete", ended
        status, served = await daemon.get(f"{round_path}/positions")
        assert status == 200
        export = tmp_path / "round.csv"
        _cli("export", str(started["id"]), "--state-dir", str(tmp_path / "state"), "-o", str(export))
    out = tmp_path / "offline.json"
    _cli("locate", str(export), "--calibration", str(calibration), *solver, "-o", str(out))
    offline = json.loads(out.read_text(encoding="utf-8"))

    assert served["stage"] == offline["stage"] == "final"
    assert served["round"] == started["id"]
    assert offline["round"] is None
    assert served["calibration"] == offline["calibration"]
    assert served["calibration"]["source"] == ("refined" if solver else "handed")
    assert len(served["nodes"]) >= 3
    # The positions to 1e-6 m, and every other key the same (numbers to the same tolerance).
    for a, b in zip(served["nodes"], offline["nodes"], strict=True):
        assert a["id"] == b["id"]
        assert abs(a["x"] - b["x"]) <= TOLERANCE_M, (a["id"], a["x"], b["x"])
        assert abs(a["y"] - b["y"]) <= TOLERANCE_M, (a["id"], a["y"], b["y"])
    strip = ("round", "updated_at")
    _close(
        {k: v for k, v in served.items() if k not in strip},
        {k: v for k, v in offline.items() if k not in strip},
        "positions",
    )
