"""The real daemon under faults: the relay unplugged mid-round, SIGKILL mid-round, SIGTERM."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest

from snapd.formats import write_calibration_toml
from snapd.sim import EmbeddedSimulator
from tests.e2e.proc import SIM_URL, Daemon, kill, running_daemon
from tests.timeouts import scaled

pytestmark = pytest.mark.slow


async def _all_samples(daemon: Daemon, round_id: int) -> list[tuple[Any, ...]]:
    out: list[tuple[Any, ...]] = []
    after: str | None = None
    while True:
        params: dict[str, Any] = {"round": round_id, "limit": 1000}
        if after is not None:
            params["after"] = after
        status, page = await daemon.get("/api/v1/measurements", **params)
        assert status == 200, page
        out += [(s["tx"], s["rx"], s["seq"], s["rssi"]) for s in page["samples"]]
        after = page["next"]
        if after is None:
            return out


async def test_the_relay_unplugged_mid_round_and_back(tmp_path: Path) -> None:
    sim = await EmbeddedSimulator.start("paper-exp1", seed=4, time_scale=20, link_dir=tmp_path / "dev")
    try:
        calibration = tmp_path / "cal.toml"
        write_calibration_toml(calibration, sim.calibration)
        args = ("--serial", sim.device_path, "--calibration", str(calibration))
        async with running_daemon(tmp_path, *args) as daemon:
            await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
            status, started = await daemon.post("/api/v1/rounds", {"polls": 30})
            assert status == 202
            path = f"/api/v1/rounds/{started['id']}"
            await daemon.wait_for(path, lambda r: r["progress"]["nodes_done"] >= 1)
            sim.unplug()
            await daemon.wait_for("/api/v1/health", lambda h: h["link"] == "down", timeout_s=scaled(10))
            await sim.plug()
            await daemon.wait_for("/api/v1/health", lambda h: h["link"] == "up", timeout_s=scaled(10))
            ended = await daemon.wait_for(
                path, lambda r: r["state"] in ("complete", "failed"), timeout_s=scaled(60)
            )
            assert ended["state"] == "complete", ended
            assert ended["progress"]["failed_nodes"] == []
            samples = await _all_samples(daemon, started["id"])
            assert len(samples) == ended["progress"]["samples"]
            status, metrics = await daemon.get("/metrics")
            assert status == 200
            assert "snapd_link_waits_total" in metrics
    finally:
        await sim.close()


async def test_sigkill_mid_round_keeps_every_stored_sample(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL, name="first") as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 200})
        assert status == 202
        path = f"/api/v1/rounds/{started['id']}"
        progress = await daemon.wait_for(path, lambda r: r["progress"]["samples"] >= 100)
        before = await _all_samples(daemon, started["id"])
        kill(daemon.proc, signal.SIGKILL)
    assert len(before) >= progress["progress"]["samples"]
    async with running_daemon(tmp_path, "--serial", SIM_URL, name="second") as daemon:
        status, cut = await daemon.get(path)
        assert status == 200
        assert cut["state"] == "failed"
        assert cut["reason"] == "restarted"
        after = await _all_samples(daemon, started["id"])
        assert set(before) <= set(after)
        assert len(after) == len(set(after))  # nothing stored twice
        # the persistent counter goes on: the next round has a new id and wire id
        status, second = await daemon.post("/api/v1/rounds", {"polls": 2})
        assert status == 202, second
        assert second["id"] == started["id"] + 1
        assert second["wire_id"] != cut["wire_id"]


async def test_sigterm_stops_the_round_and_exits_cleanly(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 200})
        assert status == 202
        await daemon.wait_for(f"/api/v1/rounds/{started['id']}", lambda r: r["state"] == "running")
        os.kill(daemon.proc.pid, signal.SIGTERM)
        assert daemon.proc.wait(timeout=scaled(20)) == 0
        log = daemon.log()
    assert "stopping" in log
    async with running_daemon(tmp_path, "--serial", SIM_URL, name="again") as daemon:
        status, body = await daemon.get(f"/api/v1/rounds/{started['id']}")
        assert status == 200
        assert body["state"] == "stopped"
        assert body["reason"] == "shutdown"


async def test_a_relay_that_stays_away_fails_the_round_link_lost(tmp_path: Path) -> None:
    sim = await EmbeddedSimulator.start("paper-exp1", seed=4, time_scale=20, link_dir=tmp_path / "dev")
    try:
        env = {"SNAPD_ROUND__LINK_WAIT_S": "1.0"}
        async with running_daemon(tmp_path, "--serial", sim.device_path, env=env) as daemon:
            await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
            status, started = await daemon.post("/api/v1/rounds", {"polls": 30})
            assert status == 202
            path = f"/api/v1/rounds/{started['id']}"
            await daemon.wait_for(path, lambda r: r["progress"]["samples"] > 0)
            sim.unplug()
            ended = await daemon.wait_for(path, lambda r: r["state"] != "running", timeout_s=scaled(20))
            assert ended["state"] == "failed"
            assert ended["reason"] == "link_lost"
            status, refused = await daemon.post("/api/v1/rounds", {"polls": 2})
            assert status == 409, refused  # no round while the link is down
            assert "link" in refused["detail"]
            await sim.plug()
            await daemon.wait_for("/api/v1/health", lambda h: h["link"] == "up", timeout_s=scaled(10))
            status, again = await daemon.post("/api/v1/rounds", {"polls": 2})
            assert status == 202, again
            assert await daemon.wait_for(f"/api/v1/rounds/{again['id']}", lambda r: r["state"] == "complete")
    finally:
        await sim.close()
