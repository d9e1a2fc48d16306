"""The real ``snapd run`` as a child process that can be killed and restarted on the same state.

Only the process started here is ever signalled, by its pid. Every wait has a deadline.
"""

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
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import aiohttp

REPO = Path(__file__).resolve().parents[2]

# Host-side deadlines for a simulator at time scale 20 (a 100 ms poll interval is 5 ms of wall
# time): every wait is short, so a five-sensor round takes a second or two.
FAST_ENV = {
    "SNAPD_DISCOVERY__LISTEN_S": "0.4",
    "SNAPD_DISCOVERY__BACKOFF_MS": "300",
    "SNAPD_DISCOVERY__RETRY_MIN_S": "0.2",
    "SNAPD_DISCOVERY__RETRY_MAX_S": "1.0",
    "SNAPD_RELAY__ANSWER_TIMEOUT_S": "0.3",
    "SNAPD_RELAY__BROADCAST_WINDOW_S": "0.2",
    "SNAPD_SERIAL__ACK_TIMEOUT_S": "0.1",
    "SNAPD_SERIAL__RECONNECT_MIN_S": "0.05",
    "SNAPD_SERIAL__RECONNECT_MAX_S": "0.2",
    "SNAPD_ROUND__ACTIVE_DONE_MARGIN_S": "1.0",
    "SNAPD_ROUND__LINK_WAIT_S": "10.0",
    "SNAPD_LOG__FORMAT": "text",
    "SNAPD_LOG__LEVEL": "info",
}


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def parse_metrics(text: str) -> dict[str, float]:
    """Prometheus text -> {name or name{labels}: value}; comment lines skipped."""
    out: dict[str, float] = {}
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        name, _, value = line.rpartition(" ")
        with contextlib.suppress(ValueError):
            out[name] = float(value)
    return out


def rss_bytes(pid: int) -> int:
    """The resident set size of a process (Linux /proc), 0 if it is gone."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return 0
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    return 0


class DaemonProcess:
    """``python -m snapd.cli.main run`` on a fixed loopback port and state directory.

    ``start()`` waits for /api/v1/health; ``kill()`` signals our child only; ``start()`` again
    restarts it on the same state directory and port.
    """

    timeout_scale = 1.0
    """Every wait below is stretched by this (the tests set SNAPD_TEST_TIMEOUT_SCALE's value)."""

    def __init__(
        self,
        workdir: Path,
        args: Sequence[str],
        *,
        env: Mapping[str, str] | None = None,
        state_dir: Path | None = None,
        token: str = "",
    ) -> None:
        self.workdir = workdir
        self.args = list(args)
        self.env = dict(env or {})
        self.state_dir = state_dir if state_dir is not None else workdir / "state"
        self.port = free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.log_path = workdir / "snapd.log"
        self.token = token
        self.proc: subprocess.Popen[bytes] | None = None
        self.session: aiohttp.ClientSession | None = None
        self.starts = 0

    # -- process ---------------------------------------------------------------------------------

    def spawn(self) -> subprocess.Popen[bytes]:
        """Start the child without waiting for it to answer."""
        env = {**os.environ, **FAST_ENV, **self.env}
        env.pop("JOURNAL_STREAM", None)
        env.pop("NOTIFY_SOCKET", None)
        if self.token:
            env["SNAPD_HTTP__API_TOKEN"] = self.token
        cmd = [sys.executable, "-m", "snapd.cli", "run", "--state-dir", str(self.state_dir)]
        cmd += ["--listen", f"127.0.0.1:{self.port}", *self.args]
        with self.log_path.open("ab") as out:
            self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
        self.starts += 1
        return self.proc

    async def start(self, timeout_s: float = 60.0) -> float:
        """Spawn and wait until health answers 200; the seconds that took."""
        t0 = time.monotonic()
        proc = self.spawn()
        if self.session is None:
            self.session = aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=10 * self.timeout_scale))
        timeout_s *= self.timeout_scale
        deadline = t0 + timeout_s
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"snapd exited with {proc.returncode}:\n{self.log_tail()}")
            with contextlib.suppress(aiohttp.ClientError, TimeoutError):
                status, _ = await self.get("/api/v1/health")
                if status == 200:
                    return time.monotonic() - t0
            if time.monotonic() > deadline:
                raise TimeoutError(f"snapd did not answer in {timeout_s} s:\n{self.log_tail()}")
            await asyncio.sleep(0.05)

    def kill(self, sig: int = signal.SIGKILL, wait_s: float = 20.0) -> int | None:
        """Signal our child (by pid) unless it already exited; reap it; its exit code."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, sig)
        try:
            return proc.wait(timeout=wait_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            return proc.wait(timeout=10)

    async def close(self) -> None:
        """SIGTERM (then SIGKILL) our child; close the HTTP session. The wait runs in a thread:
        the simulator in this loop must keep answering while the daemon shuts down."""
        await asyncio.to_thread(self.kill, signal.SIGTERM)
        if self.session is not None:
            await self.session.close()
            self.session = None

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, lines: int = 40) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def log(self) -> str:
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    # -- HTTP ------------------------------------------------------------------------------------

    def _headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token else {}

    async def get(self, path: str, **params: Any) -> tuple[int, Any]:
        assert self.session is not None
        async with self.session.get(self.base + path, params=params or None, headers=self._headers()) as r:
            return r.status, await (r.json() if r.content_type == "application/json" else r.text())

    async def post(self, path: str, body: Any = None) -> tuple[int, Any]:
        """POST ``body`` as JSON (None: an empty body, still announced as JSON, as the API wants)."""
        assert self.session is not None
        data = b"" if body is None else json.dumps(body).encode()
        headers = {"Content-Type": "application/json", **self._headers()}
        async with self.session.post(self.base + path, data=data, headers=headers) as r:
            return r.status, await (r.json() if r.content_type == "application/json" else r.text())

    async def metrics(self) -> dict[str, float]:
        status, text = await self.get("/metrics")
        if status != 200:
            raise RuntimeError(f"GET /metrics: {status}")
        return parse_metrics(str(text))

    async def wait_for(
        self, path: str, check: Callable[[Any], bool], *, timeout_s: float = 60.0, poll_s: float = 0.05
    ) -> Any:
        """GET ``path`` until ``check(body)``; the body. TimeoutError names the path and last body."""
        timeout_s *= self.timeout_scale
        deadline = time.monotonic() + timeout_s
        body: Any = None
        while time.monotonic() < deadline:
            with contextlib.suppress(aiohttp.ClientError, TimeoutError):
                status, body = await self.get(path)
                if status == 200 and check(body):
                    return body
            if not self.alive():
                raise RuntimeError(f"snapd exited:\n{self.log_tail()}")
            await asyncio.sleep(poll_s)
        raise TimeoutError(f"GET {path}: not reached in {timeout_s} s; last {body!r}")

    async def start_round(self, polls: int, *, timeout_s: float = 30.0) -> dict[str, Any]:
        """POST a round, retrying 409s (link down, a round still running) until the deadline."""
        deadline = time.monotonic() + timeout_s * self.timeout_scale
        while True:
            status, body = await self.post("/api/v1/rounds", {"polls": polls})
            if status == 202:
                round_: dict[str, Any] = body
                return round_
            if status != 409 or time.monotonic() > deadline:
                raise RuntimeError(f"POST /api/v1/rounds: {status} {body!r}")
            await asyncio.sleep(0.1)

    async def wait_round(self, round_id: int, *, timeout_s: float = 120.0) -> dict[str, Any]:
        """The round once it ended (complete, stopped or failed)."""
        ended: dict[str, Any] = await self.wait_for(
            f"/api/v1/rounds/{round_id}",
            lambda r: r["state"] in ("complete", "stopped", "failed"),
            timeout_s=timeout_s,  # scaled by wait_for
            poll_s=0.1,
        )
        return ended
