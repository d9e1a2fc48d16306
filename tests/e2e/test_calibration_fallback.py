"""Without a calibration the daemon and `snapd locate` say that the default model is in use, and
what that means for the scale: `snapd run` once per round in its log, `snapd locate` once."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from snapd.cli.main import main
from tests.e2e.proc import REPO, kill, running_daemon

pytestmark = pytest.mark.slow

NOTE = "no calibration given: the default model is used"


def _pty_sim(tmp_path: Path) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "snapd.cli",
            "sim",
            "paper-exp1",
            "--pty",
            "--time-scale",
            "20",
            "--run-for",
            "110",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    assert proc.stdout is not None
    return proc, proc.stdout.readline().strip()


def _stop(sim: subprocess.Popen[str]) -> None:
    kill(sim, signal.SIGTERM)
    if sim.stdout is not None:
        sim.stdout.close()


@pytest.mark.timeout(180)
async def test_the_daemon_says_at_each_round_that_the_default_model_sets_the_scale(tmp_path: Path) -> None:
    sim, device = _pty_sim(tmp_path)
    try:
        async with running_daemon(tmp_path, "--serial", device) as daemon:
            for _ in range(2):
                status, started = await daemon.post("/api/v1/rounds", {"polls": 2})
                assert status == 202, started
                await daemon.wait_for(
                    f"/api/v1/rounds/{started['id']}", lambda r: r["state"] in ("complete", "failed"), 60
                )
            log = daemon.log()
        notes = [line for line in log.splitlines() if NOTE in line]
        assert len(notes) == 2, log
        assert "round 1: " in notes[0]
        assert "round 2: " in notes[1]
        assert "the positions' scale, can be wrong by a factor of several" in notes[0]
        assert "--calibration FILE" in notes[0]
    finally:
        _stop(sim)


@pytest.mark.timeout(180)
async def test_with_the_scenarios_calibration_it_says_nothing(tmp_path: Path) -> None:
    from snapd.sim import load_scenario

    sim, device = _pty_sim(tmp_path)
    try:
        calibration = load_scenario("paper-exp1").source
        async with running_daemon(tmp_path, "--serial", device, "--calibration", calibration) as daemon:
            status, started = await daemon.post("/api/v1/rounds", {"polls": 2})
            assert status == 202, started
            await daemon.wait_for(
                f"/api/v1/rounds/{started['id']}", lambda r: r["state"] in ("complete", "failed"), 60
            )
            assert NOTE not in daemon.log()
    finally:
        _stop(sim)


def test_locate_says_it_once_on_stderr(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    measurements, calibration = tmp_path / "m.csv", tmp_path / "cal.toml"
    assert (
        main(
            ["sim", "paper-exp1", "--measurements", str(measurements), "--calibration-out", str(calibration)]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["locate", str(measurements)]) == 0
    out, err = capsys.readouterr()
    assert err.count(NOTE) == 1
    assert err.startswith("snapd locate: ")
    assert "--calibration FILE" in err
    assert out.startswith("{")
    assert main(["locate", str(measurements), "--calibration", str(calibration)]) == 0
    assert capsys.readouterr().err == ""
