"""``snapd run --sf-listen``: TinyOS's own client (tinyos3's ``MoteIF`` over ``SFSource``) watches
the network and talks to it while snapd owns the port; and a second snapd reaches the network
through the first one's SerialForwarder (``--serial sf@HOST:PORT``) and runs a round."""

from __future__ import annotations

import asyncio
import re
import struct
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from snapd.wire.messages import AmType
from tests.e2e import tinyos_sf
from tests.e2e.proc import REPO, SIM_URL, free_port, running_daemon
from tests.promtool import check_metrics
from tests.timeouts import scaled

pytestmark = pytest.mark.slow

NONCE = 0xBEEF


def _announces(received: list[tuple[int, int, bytes]]) -> set[int]:
    """The sensors that answered our DISCOVER (its nonce echoed in their ANNOUNCE)."""
    return {
        src
        for am, src, data in received
        if am == AmType.ANNOUNCE and struct.unpack(">H", data[:2])[0] == NONCE
    }


def _tinyos_client(
    port: int, round_started: asyncio.Event, loop: asyncio.AbstractEventLoop
) -> dict[str, Any]:
    """tinyos3's MoteIF on sf@127.0.0.1:PORT: it sends a DISCOVER of its own and collects the
    ANNOUNCEs that answer it, then the RSSI_REPORTs of the round the test starts."""
    mote = tinyos_sf.mote_if()
    listener = tinyos_sf.Collector()
    mote.addListener(listener, tinyos_sf.message_class(AmType.ANNOUNCE))
    mote.addListener(listener, tinyos_sf.message_class(AmType.RSSI_REPORT))
    source = mote.addSource(f"sf@127.0.0.1:{port}")
    try:
        # DISCOVER(nonce, backoff_ms) to every sensor, in the network's group (0x22).
        tinyos_sf.send_msg(source, 0xFFFF, AmType.DISCOVER, 0x22, struct.pack(">HH", NONCE, 300))
        answered = listener.wait_for(lambda got: len(_announces(got)) == 5, scaled(60))
        loop.call_soon_threadsafe(round_started.set)
        reported = listener.wait_for(
            lambda got: any(am == AmType.RSSI_REPORT for am, _, _ in got), scaled(90)
        )
        with listener.lock:
            return {"answered": answered, "reported": reported, "received": list(listener.received)}
    finally:
        source.cancel()
        tinyos_sf.finish_all()


async def test_tinyos_moteif_watches_and_talks_through_the_forwarder(tmp_path: Path) -> None:
    port = free_port()
    async with running_daemon(tmp_path, "--serial", SIM_URL, "--sf-listen", f"127.0.0.1:{port}") as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        ready = asyncio.Event()
        client = asyncio.create_task(
            asyncio.to_thread(_tinyos_client, port, ready, asyncio.get_running_loop())
        )
        await asyncio.wait_for(ready.wait(), scaled(90))
        status, started = await daemon.post("/api/v1/rounds", {"polls": 3})
        assert status == 202, started
        got = await asyncio.wait_for(client, scaled(120))
        _, metrics = await daemon.get("/metrics")
    assert got["answered"], f"ANNOUNCEs for our DISCOVER from {_announces(got['received'])}, not all 5"
    assert _announces(got["received"]) == {1, 2, 3, 4, 5}
    assert got["reported"], "no RSSI_REPORT reached the TinyOS client during the round"
    assert "snapd_forwarder_clients_accepted_total 1.0" in metrics.splitlines()
    # Its metrics are the ones docs/metrics.md lists, and promtool accepts them.
    exposed = {
        f.name + ("_total" if f.type == "counter" else "")
        for f in text_string_to_metric_families(metrics)
        if f.name.startswith("snapd_forwarder")
    }
    documented = set(
        re.findall(r"^\| `(snapd_forwarder_\w+)`", (REPO / "docs" / "metrics.md").read_text(), re.MULTILINE)
    )
    assert exposed == documented
    checked = check_metrics(metrics.encode())
    assert checked.returncode == 0, checked.stdout + checked.stderr
    received = next(
        line for line in metrics.splitlines() if line.startswith("snapd_forwarder_packets_received_total")
    )
    assert float(received.split()[1]) >= 1


async def test_a_second_snapd_runs_a_round_through_the_first_ones_forwarder(tmp_path: Path) -> None:
    port = free_port()
    first_dir, second_dir = tmp_path / "first", tmp_path / "second"
    first_dir.mkdir()
    second_dir.mkdir()
    async with running_daemon(first_dir, "--serial", SIM_URL, "--sf-listen", f"127.0.0.1:{port}") as first:
        await first.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        async with running_daemon(second_dir, "--serial", f"sf@127.0.0.1:{port}", name="second") as second:
            health = await second.wait_for("/api/v1/health", lambda body: body["link"] == "up")
            assert health["serial"] == f"sf@127.0.0.1:{port}"
            await second.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5, scaled(60))
            status, started = await second.post("/api/v1/rounds", {"polls": 5})
            assert status == 202, started
            ended = await second.wait_for(
                f"/api/v1/rounds/{started['id']}",
                lambda r: r["state"] in ("complete", "failed", "stopped"),
                120,
            )
            status, positions = await second.get("/api/v1/positions")
    assert ended["state"] == "complete", (ended, second.log()[-3000:])
    assert ended["progress"]["failed_nodes"] == []
    assert {n["id"] for n in positions["nodes"]} == {1, 2, 3, 4, 5}
