"""The HTTP API through other people's clients, against the real daemon on loopback.

- A client generated from the daemon's own ``/openapi.json`` by openapi-python-client (its code
  and models, imported from a temporary directory) makes the calls a user makes, and its models
  parse every answer: one type per enumeration (``Frame``, ``NodeState``, ...), not a copy per model.
- The event stream through httpx-sse and sseclient-py, the two common Python SSE clients: every
  event they hand out carries JSON data, also after heartbeats (httpx-sse used to get an empty
  ``message`` event from the opening ``retry:`` and from every heartbeat after the first id).
"""

from __future__ import annotations

import asyncio
import importlib
import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import aiohttp
import httpx
import httpx_sse
import pytest
import sseclient

from tests.e2e.proc import SIM_URL, Daemon, running_daemon
from tests.timeouts import scaled

pytestmark = pytest.mark.slow

KINDS = {"round", "positions", "node", "link", "reset"}
TOKEN = "generated-client-token"


def _generate_client(spec: bytes, where: Path) -> Any:
    """openapi-python-client's package for ``spec`` (``snapd_client``), imported."""
    where.mkdir()
    (where / "openapi.json").write_bytes(spec)
    # No post hooks: the generator would run ruff over its output, which is not what is tested.
    (where / "config.yaml").write_text("post_hooks: []\npackage_name_override: snapd_client\n")
    tool = Path(sys.executable).with_name("openapi-python-client")
    done = subprocess.run(
        [str(tool), "generate", "--path", "openapi.json", "--config", "config.yaml", "--meta", "none"],
        cwd=where,
        capture_output=True,
        text=True,
        timeout=scaled(120),
        check=False,
    )
    output = done.stdout + done.stderr
    assert done.returncode == 0, output
    # Every schema was understood: the generator warns about any it could not use.
    assert "Warning" not in output, output
    assert "Error" not in output, output
    sys.path.insert(0, str(where))
    try:
        importlib.invalidate_caches()
        return importlib.import_module("snapd_client")
    finally:
        sys.path.remove(str(where))


def _module(package: Any, name: str) -> Any:
    return importlib.import_module(f"{package.__name__}.{name}")


def _use_generated_client(package: Any, base: str) -> dict[str, Any]:
    """The calls a user makes, through the generated functions; what they returned."""
    api = f"{package.__name__}.api.default"
    client = package.AuthenticatedClient(base_url=base, token=TOKEN, raise_on_unexpected_status=True)
    out: dict[str, Any] = {}
    with client as c:
        deadline = time.monotonic() + scaled(60)
        while True:
            nodes = importlib.import_module(f"{api}.list_nodes").sync(client=c)
            if len(nodes.nodes) == 5:
                break
            assert time.monotonic() < deadline, "the sensors were never discovered"
            time.sleep(0.2)
        out["nodes"] = nodes
        out["health"] = importlib.import_module(f"{api}.get_health").sync(client=c)
        round_in = _module(package, "models").RoundIn(polls=6)
        out["started"] = importlib.import_module(f"{api}.start_round").sync(client=c, body=round_in)
        round_id = out["started"].id
        get_round = importlib.import_module(f"{api}.get_round")
        while True:
            ended = get_round.sync(client=c, id=round_id)
            if ended.state.value in ("complete", "stopped", "failed"):
                break
            assert time.monotonic() < deadline + 60, f"round {round_id} did not end"
            time.sleep(0.2)
        out["ended"] = ended
        out["positions"] = importlib.import_module(f"{api}.get_positions").sync(client=c)
        out["rounds"] = importlib.import_module(f"{api}.list_rounds").sync(client=c, limit=10)
        out["measurements"] = importlib.import_module(f"{api}.list_measurements").sync(
            client=c, round_=round_id, limit=5
        )
        out["nearest"] = importlib.import_module(f"{api}.query_nearest").sync(client=c, x=0.0, y=0.0)
        out["distance"] = importlib.import_module(f"{api}.query_distance").sync(client=c, a=1, b=2)
        out["calibration"] = importlib.import_module(f"{api}.get_calibration").sync(client=c)
        out["missing"] = get_round.sync_detailed(client=c, id=999)
    return out


async def test_a_generated_client_drives_the_daemon(tmp_path: Path) -> None:
    env = {"SNAPD_HTTP__API_TOKEN": TOKEN}
    async with running_daemon(tmp_path, "--serial", SIM_URL, env=env) as daemon:
        async with daemon.session.get(daemon.base + "/openapi.json") as resp:
            spec = await resp.read()
        package = await asyncio.to_thread(_generate_client, spec, tmp_path / "client")
        models = _module(package, "models")
        # One class per enumeration, shared by every model that has that field.
        for name in ("Frame", "Stage", "NodeState", "RoundState", "Flag", "LinkState", "RssiUnit"):
            assert hasattr(models, name), name
        assert not [
            name
            for name in dir(models)
            if name.endswith(("Frame", "Stage")) and name not in ("Frame", "Stage")
        ]
        got = await asyncio.to_thread(_use_generated_client, package, daemon.base)

    assert {n.state for n in got["nodes"].nodes} <= set(models.NodeState)
    assert got["health"].link == models.LinkState.UP
    assert got["started"].state in (models.RoundState.PENDING, models.RoundState.RUNNING)
    assert got["ended"].state == models.RoundState.COMPLETE
    assert got["positions"].stage == models.Stage.FINAL
    assert got["positions"].frame == models.Frame.RELATIVE
    assert {n.id for n in got["positions"].nodes} == {1, 2, 3, 4, 5}
    assert all(isinstance(f, models.Flag) for n in got["positions"].nodes for f in n.flags)
    assert got["rounds"].rounds[0].id == got["started"].id
    assert len(got["measurements"].samples) == 5
    assert got["nearest"].nearest is not None
    assert got["distance"].distance > 0
    assert got["calibration"].unit in set(models.RssiUnit)
    assert got["missing"].status_code == 404
    assert got["missing"].parsed.error == "not_found"


def _quiet_daemon_env() -> dict[str, str]:
    """A daemon whose stream goes idle after discovery: heartbeats every 0.2 s."""
    return {"SNAPD_HTTP__SSE_HEARTBEAT_S": "0.2"}


def _httpx_events(base: str, until: float) -> list[httpx_sse.ServerSentEvent]:
    events: list[httpx_sse.ServerSentEvent] = []
    with (
        httpx.Client(timeout=httpx.Timeout(10.0)) as client,
        httpx_sse.connect_sse(client, "GET", base + "/api/v1/events") as source,
    ):
        for event in source.iter_sse():
            events.append(event)
            if time.monotonic() > until:
                break
    return events


def _sseclient_events(base: str, until: float) -> list[Any]:
    events: list[Any] = []
    with (
        httpx.Client(timeout=httpx.Timeout(10.0)) as client,
        client.stream("GET", base + "/api/v1/events") as response,
    ):
        chunks: Iterator[bytes] = response.iter_bytes()
        for event in sseclient.SSEClient(chunks).events():
            events.append(event)
            if time.monotonic() > until:
                break
    return events


async def _count_heartbeats(daemon: Daemon, stop: asyncio.Event) -> int:
    """Heartbeat comment lines seen on a stream of its own until ``stop``."""
    beats = 0
    async with daemon.session.get(daemon.base + "/api/v1/events", timeout=aiohttp.ClientTimeout()) as resp:
        while not stop.is_set():
            try:
                line = await asyncio.wait_for(resp.content.readline(), 1.0)  # not a deadline: a poll
            except TimeoutError:
                continue
            beats += line == b": keepalive\n"
    return beats


@pytest.mark.parametrize("library", ["httpx-sse", "sseclient-py"])
async def test_sse_clients_get_only_events_with_json_data(tmp_path: Path, library: str) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL, env=_quiet_daemon_env()) as daemon:
        # Discovery's node events come first; then the stream idles on heartbeats for 3 s, and
        # one more event (a round's) must come through after them.
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        stop = asyncio.Event()
        beats = asyncio.create_task(_count_heartbeats(daemon, stop))
        read = _httpx_events if library == "httpx-sse" else _sseclient_events
        idle_until = time.monotonic() + 3.0  # not a deadline: the stream is left idle until then
        reading = asyncio.create_task(asyncio.to_thread(read, daemon.base, idle_until))
        await asyncio.sleep(3.0)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 2})
        assert status == 202, started
        events = await asyncio.wait_for(reading, scaled(60))
        stop.set()
        heartbeats = await beats
    assert heartbeats >= 3, heartbeats  # the stream did go idle: heartbeats were sent
    assert events, "no event at all"
    for event in events:
        assert event.event in KINDS, (event.event, event.data)
        assert isinstance(json.loads(event.data), dict)
        assert event.id
    # The opening's retry hint reaches the client with the first event.
    assert str(events[0].retry) == "2000"
    assert any(e.event == "round" for e in events), [e.event for e in events]
