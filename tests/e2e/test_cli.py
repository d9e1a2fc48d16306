"""``snapd run`` refusing bad configuration (exit 78, the key named) and its default network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.e2e.proc import REPO, running_daemon
from tests.timeouts import scaled

pytestmark = pytest.mark.slow


def _run(tmp_path: Path, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    import os

    full = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "snapd.cli", "run", "--state-dir", str(tmp_path / "state"), *args],
        cwd=REPO,
        env=full,
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )


@pytest.mark.parametrize(
    ("toml", "env", "key"),
    [
        ("[round]\npolls = 0\n", {}, "round.polls"),
        ("[http]\nlisten = '0.0.0.0:8080'\n", {}, "http.listen"),
        ("[serial]\nurl = 'sim://no-such-scenario'\n", {}, "serial.url: no-such-scenario"),
        ("", {"SNAPD_RELAY__ANSWER_TIMEOUT_S": "soon"}, "relay.answer_timeout_s"),
        ("[round]\npols = 3\n", {}, "round.pols"),
    ],
)
def test_a_bad_configuration_exits_78_naming_the_key(
    tmp_path: Path, toml: str, env: dict[str, str], key: str
) -> None:
    config = tmp_path / "snapd.toml"
    config.write_text(toml, encoding="utf-8")
    done = _run(tmp_path, "--config", str(config), env=env)
    assert done.returncode == 78, done.stderr
    assert key in done.stderr
    assert "Traceback" not in done.stderr


async def test_without_config_or_serial_it_runs_the_simulated_network(tmp_path: Path) -> None:
    async with running_daemon(tmp_path) as daemon:
        first = daemon.log().splitlines()[0]
        assert "sim://paper-exp1" in first
        assert "simulated" in first
        status, health = await daemon.get("/api/v1/health")
        assert status == 200
        assert health["serial"] == "sim://paper-exp1"
        # the demo's continuous rounds start by themselves, in real time: positions within seconds
        positions = await daemon.wait_for(
            "/api/v1/positions",
            lambda p: p["stage"] != "none" and sum(n["localizable"] for n in p["nodes"]) >= 3,
            timeout_s=30,
        )
        assert positions["round"] == 1
        # a user's round replaces the demo's series instead of meeting a 409
        status, started = await daemon.post("/api/v1/rounds", {"polls": 2})
        assert status == 202, started
        assert started["id"] > positions["round"]
        status, rounds = await daemon.get("/api/v1/rounds")
        assert status == 200
        demo = next(r for r in rounds["rounds"] if r["id"] == positions["round"])
        assert demo["state"] in ("complete", "stopped")


async def test_once_the_user_has_stopped_the_demo_their_rounds_are_never_preempted(tmp_path: Path) -> None:
    async with running_daemon(tmp_path) as daemon:
        health = await daemon.wait_for(
            "/api/v1/health", lambda h: h.get("round") is not None, timeout_s=scaled(30)
        )
        status, _ = await daemon.post(f"/api/v1/rounds/{health['round']}/stop")
        assert status == 200
        await daemon.wait_for("/api/v1/health", lambda h: h.get("round") is None, timeout_s=scaled(30))
        status, mine = await daemon.post("/api/v1/rounds", {"polls": 20})
        assert status == 202, mine
        # a second request while the user's own round runs is refused, not let to stop it
        status, refused = await daemon.post("/api/v1/rounds", {"polls": 2})
        assert status == 409, refused
        status, still = await daemon.get(f"/api/v1/rounds/{mine['id']}")
        assert status == 200
        assert still["state"] in ("pending", "running")


def test_python_dash_m_snapd_is_the_snapd_command() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "snapd", "run", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: snapd run")
