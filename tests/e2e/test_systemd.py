"""The real daemon under a (stand-in) service manager: sd_notify messages, the watchdog, SIGHUP."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
from pathlib import Path

import pytest

from tests.e2e.proc import SIM_URL, running_daemon
from tests.timeouts import scaled

pytestmark = pytest.mark.slow


class NotifySocket:
    """The service manager's end of NOTIFY_SOCKET: a datagram socket collecting messages."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.setblocking(False)
        self.messages: list[str] = []

    async def wait_for(self, key: str, timeout_s: float = scaled(20.0)) -> str:
        """The next message carrying ``key`` (e.g. ``READY=1``)."""
        loop = asyncio.get_running_loop()
        async with asyncio.timeout(timeout_s):
            while True:
                data = await loop.sock_recv(self.sock, 4096)
                message = data.decode()
                self.messages.append(message)
                if key in message.splitlines():
                    return message

    def close(self) -> None:
        self.sock.close()


async def test_ready_watchdog_reload_and_stopping(tmp_path: Path) -> None:
    notify = NotifySocket(tmp_path / "notify")
    config = tmp_path / "snapd.toml"
    config.write_text(f"[serial]\nurl = '{SIM_URL}'\n", encoding="utf-8")
    env = {"NOTIFY_SOCKET": str(notify.path), "WATCHDOG_USEC": "400000"}
    try:
        async with running_daemon(tmp_path, "--config", str(config), env=env) as daemon:
            ready = await notify.wait_for("READY=1")
            assert any(line.startswith("STATUS=link") for line in ready.splitlines()), ready
            await notify.wait_for("WATCHDOG=1")
            await notify.wait_for("WATCHDOG=1")  # pinged again and again, not once

            config.write_text(f"[serial]\nurl = '{SIM_URL}'\n[round]\npolls = 3\n", encoding="utf-8")
            os.kill(daemon.proc.pid, signal.SIGHUP)
            await notify.wait_for("RELOADING=1")
            await notify.wait_for("READY=1")
            assert "configuration reloaded" in daemon.log()
            await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
            status, started = await daemon.post("/api/v1/rounds", {})
            assert status == 202, started
            assert started["polls"] == 3  # the reloaded default

            config.write_text("[round]\npolls = -1\n", encoding="utf-8")  # a bad edit is refused
            os.kill(daemon.proc.pid, signal.SIGHUP)
            await notify.wait_for("READY=1")
            assert "round.polls" in daemon.log()
            assert (await daemon.get("/api/v1/health"))[0] == 200

            os.kill(daemon.proc.pid, signal.SIGTERM)
            await notify.wait_for("STOPPING=1")
            assert await asyncio.to_thread(daemon.proc.wait, 20) == 0
    finally:
        notify.close()
