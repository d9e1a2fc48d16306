"""The real ``snapd run`` as a child process: started on a free loopback port, stopped by its pid."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

from benchmarks.reliability.daemon import FAST_ENV as RELIABILITY_FAST_ENV
from tests.timeouts import scaled

REPO = Path(__file__).resolve().parents[2]

# The reliability suite's fast host-side deadlines (simulator at time scale 20), with a shorter
# wait for a lost link so that the link-lost tests end sooner.
FAST_ENV = {**RELIABILITY_FAST_ENV, "SNAPD_ROUND__LINK_WAIT_S": "5.0"}
SIM_URL = "sim://paper-exp1?time_scale=20&seed=5"
JSON_HEADERS = {"Content-Type": "application/json"}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@dataclass
class Daemon:
    """One ``snapd run`` process and an HTTP session to it."""

    proc: subprocess.Popen[bytes]
    base: str
    session: aiohttp.ClientSession
    log_path: Path
    extra: dict[str, Any] = field(default_factory=dict)

    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    async def get(self, path: str, **params: Any) -> tuple[int, Any]:
        async with self.session.get(self.base + path, params=params or None) as resp:
            return resp.status, await _body(resp)

    async def post(self, path: str, body: Any = None) -> tuple[int, Any]:
        """POST ``body`` as JSON (None: an empty body, still announced as JSON, as the API wants)."""
        data = b"" if body is None else json.dumps(body).encode()
        async with self.session.post(self.base + path, data=data, headers=JSON_HEADERS) as resp:
            return resp.status, await _body(resp)

    async def wait_for(self, path: str, check: Any, timeout_s: float = scaled(30.0), **params: Any) -> Any:
        """GET ``path`` until ``check(body)`` holds; the last body. TimeoutError names the path.
        ``timeout_s`` is stretched by SNAPD_TEST_TIMEOUT_SCALE (a bound on a hang, not a speed check)."""
        timeout_s = scaled(timeout_s)
        deadline = time.monotonic() + timeout_s
        body: Any = None
        while time.monotonic() < deadline:
            status, body = await self.get(path, **params)
            if status == 200 and check(body):
                return body
            if self.proc.poll() is not None:
                raise AssertionError(f"snapd exited with {self.proc.returncode}:\n{self.log()}")
            await asyncio.sleep(0.1)
        raise TimeoutError(f"GET {path}: condition not met in {timeout_s} s; last body {body!r}")


async def _body(resp: aiohttp.ClientResponse) -> Any:
    if resp.content_type == "application/json":
        return await resp.json()
    return await resp.text()


def spawn(
    args: Sequence[str], *, state_dir: Path, env: Mapping[str, str] | None = None, log_path: Path
) -> subprocess.Popen[bytes]:
    """``python -m snapd.cli.main run ARGS`` with stdout and stderr to ``log_path``."""
    full_env = {**os.environ, **FAST_ENV, **(env or {})}
    full_env.pop("JOURNAL_STREAM", None)
    out = log_path.open("ab")
    try:
        return subprocess.Popen(
            [sys.executable, "-m", "snapd.cli", "run", "--state-dir", str(state_dir), *args],
            cwd=REPO,
            env=full_env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    finally:
        out.close()


def kill(proc: subprocess.Popen[bytes] | subprocess.Popen[str], sig: int = signal.SIGKILL) -> None:
    """Signal the process we started (by its pid) unless it has exited, then reap it."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=scaled(10))
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=scaled(10))


@contextlib.asynccontextmanager
async def running_daemon(
    tmp_path: Path,
    *args: str,
    env: Mapping[str, str] | None = None,
    name: str = "snapd",
    start_timeout_s: float = scaled(30.0),
) -> AsyncIterator[Daemon]:
    """A started daemon whose health answers; stopped (SIGTERM, then SIGKILL) however the test ends."""
    port = free_port()
    state_dir = tmp_path / "state"
    log_path = tmp_path / f"{name}.log"
    proc = spawn(["--listen", f"127.0.0.1:{port}", *args], state_dir=state_dir, env=env, log_path=log_path)
    session = aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=scaled(10)))
    daemon = Daemon(proc, f"http://127.0.0.1:{port}", session, log_path)
    start_timeout_s = scaled(start_timeout_s)
    try:
        deadline = time.monotonic() + start_timeout_s
        while True:
            if proc.poll() is not None:
                raise AssertionError(f"snapd exited with {proc.returncode}:\n{daemon.log()}")
            with contextlib.suppress(aiohttp.ClientError):
                status, _ = await daemon.get("/api/v1/health")
                if status == 200:
                    break
            if time.monotonic() > deadline:
                raise TimeoutError(f"snapd did not answer in {start_timeout_s} s:\n{daemon.log()}")
            await asyncio.sleep(0.1)
        yield daemon
    finally:
        await session.close()
        kill(proc, signal.SIGTERM)
