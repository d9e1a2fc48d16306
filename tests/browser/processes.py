"""The real programs for the page tests: `snapd run` and `snapd sim --pty` as child processes.

Each is started with its own pid kept, stopped by that pid only (SIGTERM, then SIGKILL after a
bounded wait), and bound to 127.0.0.1 on a free port.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import socket
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import aiohttp

from tests.timeouts import scaled

SNAPD = [sys.executable, "-c", "import sys; from snapd.cli.main import main; sys.exit(main())"]
STOP_WAIT_S = scaled(10.0)


def free_port() -> int:
    """A TCP port free on 127.0.0.1 right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Child:
    """A started child process, its name for messages, and where its stderr goes."""

    name: str
    process: asyncio.subprocess.Process
    log: Path
    drain: asyncio.Task[None] | None = (
        None  # reads a piped stdout to its end, so the child never blocks on it
    )

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_tail(self, lines: int = 30) -> str:
        text = self.log.read_text(errors="replace") if self.log.exists() else ""
        return "\n".join(text.splitlines()[-lines:])

    async def kill(self) -> None:
        """SIGKILL, by pid (the link-down test: the simulator dies without a word)."""
        if self.process.returncode is None:
            self.process.send_signal(signal.SIGKILL)
            await self.process.wait()
        await self._end_drain()

    async def _end_drain(self) -> None:
        if self.drain is not None:
            await asyncio.wait_for(self.drain, STOP_WAIT_S)
            self.drain = None

    async def stop(self) -> None:
        """SIGTERM, then SIGKILL if it has not exited within STOP_WAIT_S."""
        if self.process.returncode is not None:
            await self._end_drain()
            return
        self.process.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(self.process.wait(), STOP_WAIT_S)
        except TimeoutError:
            await self.kill()
        await self._end_drain()


async def start(
    name: str, args: list[str], log: Path, *, stdout_pipe: bool = False, env: dict[str, str] | None = None
) -> Child:
    """Starts `snapd ARGS...` with stderr (and stdout unless piped) appended to `log`; `env` adds
    variables to this process's environment."""
    out = log.open("ab")
    try:
        process = await asyncio.create_subprocess_exec(
            *SNAPD,
            *args,
            stdin=asyncio.subprocess.DEVNULL,
            stdout=asyncio.subprocess.PIPE if stdout_pipe else out,
            stderr=out,
            env={**os.environ, **(env or {})},
        )
    finally:
        out.close()
    return Child(name, process, log)


async def wait_healthy(child: Child, base_url: str, *, timeout_s: float = scaled(30.0)) -> None:
    """Returns once GET /api/v1/health answers 200; raises with the child's log if it exits or never does."""
    loop = asyncio.get_running_loop()
    timeout_s = scaled(timeout_s)
    deadline = loop.time() + timeout_s
    async with aiohttp.ClientSession() as session:
        while loop.time() < deadline:
            if child.process.returncode is not None:
                raise AssertionError(
                    f"{child.name} exited with {child.process.returncode}:\n{child.log_tail()}"
                )
            with contextlib.suppress(aiohttp.ClientError, OSError):
                async with session.get(f"{base_url}api/v1/health") as response:
                    if response.status == 200:
                        return
            await asyncio.sleep(0.1)
    raise AssertionError(f"{child.name} did not answer health within {timeout_s} s:\n{child.log_tail()}")


async def read_device_path(child: Child, *, timeout_s: float = scaled(15.0)) -> str:
    """The first stdout line of `snapd sim --pty`: the device path it serves."""
    assert child.process.stdout is not None
    try:
        line = await asyncio.wait_for(child.process.stdout.readline(), scaled(timeout_s))
    except TimeoutError:
        raise AssertionError(f"{child.name} printed no device path:\n{child.log_tail()}") from None
    path = line.decode().strip()
    if not path:
        raise AssertionError(f"{child.name} exited before printing its device path:\n{child.log_tail()}")
    child.drain = asyncio.create_task(_discard(child.process.stdout))
    return path


async def _discard(stream: asyncio.StreamReader) -> None:
    while await stream.read(4096):
        pass


async def get(url: str) -> Any:
    """A 200 answer's body from the daemon: JSON decoded, else text (without blocking the loop)."""
    async with aiohttp.ClientSession() as session, session.get(url) as response:
        assert response.status == 200
        return await (response.json() if response.content_type == "application/json" else response.text())
