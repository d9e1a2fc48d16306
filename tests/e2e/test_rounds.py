"""The real daemon on the embedded simulated network: discover, run rounds, stop one."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from snapd.sim import load_scenario
from tests.e2e.geometry import aligned_errors, rmse
from tests.e2e.proc import SIM_URL, Daemon, running_daemon
from tests.timeouts import scaled

pytestmark = pytest.mark.slow


async def _round_ended(daemon: Daemon, round_id: int, timeout_s: float = scaled(60.0)) -> dict[str, Any]:
    body: dict[str, Any] = await daemon.wait_for(
        f"/api/v1/rounds/{round_id}", lambda r: r["state"] in ("complete", "stopped", "failed"), timeout_s
    )
    return body


async def _events(daemon: Daemon, seen: list[tuple[str, dict[str, Any]]]) -> None:
    """Collect the events of the SSE stream as (event, data) (until cancelled)."""
    async with daemon.session.get(daemon.base + "/api/v1/events", timeout=aiohttp.ClientTimeout()) as resp:
        event = ""
        async for raw in resp.content:
            line = raw.decode().rstrip("\n")
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                seen.append((event, json.loads(line.split(":", 1)[1])))


async def test_discover_then_a_round_locates_the_sensors(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        nodes = (await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5))["nodes"]
        assert {n["id"] for n in nodes} == {1, 2, 3, 4, 5}
        assert [n["relay"] for n in nodes].count(True) == 1
        health = (await daemon.get("/api/v1/health"))[1]
        assert health["link"] == "up"
        assert health["calibration"] == {"source": "scenario", "name": "paper-exp1"}
        assert "calibration: scenario (paper-exp1)" in daemon.log().splitlines()[0]

        events: list[tuple[str, dict[str, Any]]] = []
        listener = asyncio.create_task(_events(daemon, events))
        try:
            status, started = await daemon.post("/api/v1/rounds", {"polls": 20})
            assert status == 202, started
            assert started["state"] in ("pending", "running")
            status, again = await daemon.post("/api/v1/rounds", {"polls": 20})
            assert status == 409, again  # one round at a time
            ended = await _round_ended(daemon, started["id"])
        finally:
            listener.cancel()
            with pytest.raises(asyncio.CancelledError):
                await listener
        assert ended["state"] == "complete", ended
        assert ended["progress"]["nodes_done"] == 5
        assert ended["progress"]["failed_nodes"] == []

        status, positions = await daemon.get("/api/v1/positions")
        assert status == 200
        assert positions["stage"] == "final"
        assert positions["round"] == started["id"]
        streamed = [data for kind, data in events if kind == "positions" and data["stage"] == "streaming"]
        assert streamed, "positions never moved during the round"
        actives = [data["id"] for kind, data in events if kind == "node" and data["state"] == "active"]
        assert actives == [1, 2, 3, 4, 5]  # each sensor active once, in turn
        assert any(kind == "round" and data["state"] == "running" for kind, data in events)
        # started_at is set once: what the running round showed is what the finished one keeps
        # (the store used to stamp its own, later time when the round completed).
        shown = {data["started_at"] for kind, data in events if kind == "round" and data["started_at"]}
        assert shown == {ended["started_at"]}, shown
        estimate = {n["id"]: (n["x"], n["y"]) for n in positions["nodes"]}
        errors = aligned_errors(estimate, load_scenario("paper-exp1").truth())
        # 5 sensors in 6 x 7 m, sensor 5 biased, shadowing 2.5 dB: this channel realization (seed
        # 5) allows about 0.8 m RMS after alignment (measured with snapd.estimator.locate on the
        # same samples); a daemon that lost, doubled or mislabelled samples lands far off.
        assert rmse(errors) < 1.5, errors
        assert max(errors.values()) < 2.0, errors

        status, page = await daemon.get("/api/v1/measurements", round=started["id"], limit=50)
        assert status == 200
        assert page["total"] == ended["progress"]["samples"] > 0
        assert len(page["samples"]) == 50
        assert page["next"] is not None
        status, stored = await daemon.get(f"/api/v1/rounds/{started['id']}/positions")
        assert status == 200
        assert stored["nodes"] == positions["nodes"]


async def test_stop_mid_round(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 200})
        assert status == 202
        round_path = f"/api/v1/rounds/{started['id']}"
        await daemon.wait_for(round_path, lambda r: r["state"] == "running" and r["progress"]["samples"] > 0)
        status, stopped = await daemon.post(f"{round_path}/stop")
        assert status == 200, stopped
        ended = await _round_ended(daemon, started["id"], timeout_s=scaled(10))
        assert ended["state"] == "stopped"
        assert ended["progress"]["nodes_done"] < 5
        # a new round is accepted at once: nothing of the stopped one is left running
        status, second = await daemon.post("/api/v1/rounds", {"polls": 2})
        assert status == 202, second
        assert (await _round_ended(daemon, second["id"]))["state"] == "complete"


async def test_continuous_rounds_repeat_until_stopped(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, first = await daemon.post("/api/v1/rounds", {"polls": 2, "continuous": True})
        assert status == 202
        rounds = await daemon.wait_for(
            "/api/v1/rounds", lambda body: sum(r["state"] == "complete" for r in body["rounds"]) >= 2
        )
        # Stop the round that runs now. At time scale 20 a 2-poll round takes about half a second,
        # so the one seen running may finish before the stop arrives (stopping a finished round
        # returns it as is, and the series goes on): stop what health names until nothing runs.
        for _ in range(20):
            _, health = await daemon.get("/api/v1/health")
            if health.get("round") is None:
                break
            status, _ = await daemon.post(f"/api/v1/rounds/{health['round']}/stop")
            assert status == 200
            await asyncio.sleep(0.2)
        await daemon.wait_for("/api/v1/health", lambda h: h.get("round") is None, timeout_s=scaled(10))
        rounds = (await daemon.get("/api/v1/rounds"))[1]["rounds"]
        ids = sorted(r["id"] for r in rounds)
        assert ids == list(range(first["id"], first["id"] + len(ids)))
        assert all(r["state"] in ("complete", "stopped") for r in rounds)
        assert len({r["wire_id"] for r in rounds}) == len(rounds)


async def test_anchors_from_the_command_line_give_the_absolute_frame(tmp_path: Path) -> None:
    truth = load_scenario("paper-exp1").truth()
    anchors = tmp_path / "anchors.csv"
    anchors.write_text(
        "id,x,y\n" + "".join(f"{i},{truth[i][0]},{truth[i][1]}\n" for i in (1, 2, 3, 4)), encoding="utf-8"
    )
    async with running_daemon(tmp_path, "--serial", SIM_URL, "--anchors", str(anchors)) as daemon:
        status, listed = await daemon.get("/api/v1/anchors")
        assert status == 200
        assert {a["id"] for a in listed} == {1, 2, 3, 4}
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 10})
        assert status == 202
        assert (await _round_ended(daemon, started["id"]))["state"] == "complete"
        positions = (await daemon.get("/api/v1/positions"))[1]
        assert positions["frame"] == "absolute"
        by_id = {n["id"]: n for n in positions["nodes"]}
        for i in (1, 2, 3, 4):  # the anchors stay where they were put
            assert abs(by_id[i]["x"] - truth[i][0]) < 0.1
            assert abs(by_id[i]["y"] - truth[i][1]) < 0.1
        # the free sensor (the biased one) within 1.5 m of the truth in absolute coordinates
        assert math.hypot(by_id[5]["x"] - truth[5][0], by_id[5]["y"] - truth[5][1]) < 1.5, by_id[5]
