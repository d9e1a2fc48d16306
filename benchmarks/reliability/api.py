"""The HTTP API of a real daemon under hostile clients: schemathesis, missing tokens, oversized
bodies, slow clients. Loopback only; every client bounded in count and time.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import re
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import aiohttp

from benchmarks.reliability.daemon import DaemonProcess

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
CHECKS = "not_a_server_error,response_schema_conformance,status_code_conformance,content_type_conformance"
STATE_CHANGING = ("post", "put", "patch", "delete")
SIM_URL = "sim://paper-exp1?time_scale=20&seed=3"


@dataclass
class SchemathesisResult:
    exit_code: int
    cases: int
    passed: bool
    summary: str


async def schemathesis(
    base: str,
    workdir: Path,
    *,
    examples: int,
    seed: int = 1,
    token: str = "",
    phases: str | None = None,
    timeout_s: float = 900.0,
) -> SchemathesisResult:
    """``schemathesis run`` on the daemon's /openapi.json (every phase unless ``phases``; the SSE
    stream excluded: it never ends). Checks: no 5xx, responses match their schema, status and
    content type."""
    cmd = [sys.executable, "-m", "schemathesis.cli", "run", f"{base}/openapi.json", "-n", str(examples)]
    cmd += ["--seed", str(seed), "-w", "1", "--checks", CHECKS, "--exclude-path", "/api/v1/events"]
    cmd += ["--request-timeout", "10", "--no-color", "--suppress-health-check", "all"]
    if token:
        cmd += ["-H", f"Authorization: Bearer {token}"]
    if phases:
        cmd += ["--phases", phases]
    # Deep and wide bodies among the generated ones (st_hooks.py), importable from the repository.
    root = REPO_ROOT
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "benchmarks.reliability.st_hooks", "PYTHONPATH": path}
    proc = await asyncio.create_subprocess_exec(
        *cmd, cwd=workdir, env=env, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT
    )
    try:
        out, _ = await asyncio.wait_for(proc.communicate(), timeout_s)
    except TimeoutError:
        proc.kill()
        await proc.wait()
        raise
    text = out.decode(errors="replace")
    found = re.search(r"(\d+) generated", text)
    cases = int(found.group(1)) if found else 0
    code = proc.returncode if proc.returncode is not None else -1
    # The FAILURES section whole (what failed and how to reproduce it), else the last lines.
    start = text.find("= FAILURES =")
    tail = text[text.rfind("\n", 0, start) + 1 :] if start >= 0 else "\n".join(text.splitlines()[-40:])
    return SchemathesisResult(exit_code=code, cases=cases, passed=code == 0, summary=tail)


async def state_changing_operations(daemon: DaemonProcess) -> list[tuple[str, str]]:
    """(METHOD, path with {params} set to 1) of every state-changing operation in /openapi.json."""
    status, spec = await daemon.get("/openapi.json")
    assert status == 200, spec
    out = []
    for path, item in spec["paths"].items():
        for method in item:
            if method in STATE_CHANGING:
                out.append((method.upper(), re.sub(r"\{[^}]+\}", "1", path)))
    return sorted(out)


async def unauthorized(daemon: DaemonProcess) -> dict[str, tuple[int, int]]:
    """{"METHOD path": (status without a token, status with a wrong one)}."""
    assert daemon.session is not None
    out: dict[str, tuple[int, int]] = {}
    for method, path in await state_changing_operations(daemon):
        got = []
        for headers in ({}, {"Authorization": "Bearer wrong-token"}):
            async with daemon.session.request(method, daemon.base + path, json={}, headers=headers) as r:
                got.append(r.status)
        out[f"{method} {path}"] = (got[0], got[1])
    return out


async def oversized(daemon: DaemonProcess, limit: int) -> dict[str, int]:
    """Statuses of bodies twice the limit: with Content-Length, and chunked (no length)."""
    assert daemon.session is not None
    body = b'{"polls": 1, "pad": "' + b"x" * (2 * limit) + b'"}'
    headers = {"Content-Type": "application/json", **daemon._headers()}

    async def chunks() -> Any:
        for k in range(0, len(body), 1024):
            yield body[k : k + 1024]

    out: dict[str, int] = {}
    for name, method, path in (
        ("POST /api/v1/rounds", "POST", "/api/v1/rounds"),
        ("PUT /api/v1/calibration", "PUT", "/api/v1/calibration"),
    ):
        async with daemon.session.request(method, daemon.base + path, data=body, headers=headers) as r:
            out[f"{name} (Content-Length)"] = r.status
        async with daemon.session.request(method, daemon.base + path, data=chunks(), headers=headers) as r:
            out[f"{name} (chunked)"] = r.status
    return out


@dataclass
class SlowResult:
    slow_clients: int
    held_s: float
    requests: int
    failures: int
    latencies_s: list[float] = field(default_factory=list)

    @property
    def p50_s(self) -> float:
        return statistics.median(self.latencies_s) if self.latencies_s else 0.0

    @property
    def max_s(self) -> float:
        return max(self.latencies_s, default=0.0)


async def slow_clients(daemon: DaemonProcess, *, clients: int, hold_s: float) -> SlowResult:
    """``clients`` connections that dribble a request's headers a byte at a time (slowloris) and
    a body slowly, for ``hold_s``; meanwhile one normal client GETs /api/v1/health in a loop."""
    host, port = "127.0.0.1", daemon.port
    writers: list[asyncio.StreamWriter] = []
    stop = asyncio.Event()

    async def dribble(k: int) -> None:
        with contextlib.suppress(OSError):
            _, writer = await asyncio.open_connection(host, port)
            writers.append(writer)
            head = b"POST /api/v1/rounds HTTP/1.1\r\nHost: x\r\nContent-Length: 100000\r\n"
            if k % 2:
                head += b"\r\n"  # the headers whole, then a body that never finishes
            for b in head:
                if stop.is_set():
                    return
                writer.write(bytes([b]))
                await writer.drain()
                await asyncio.sleep(0.2)
            while not stop.is_set():
                writer.write(b"x" if k % 2 else b"X-Slow: 1\r\n")
                await writer.drain()
                await asyncio.sleep(0.2)

    tasks = [asyncio.create_task(dribble(k)) for k in range(clients)]
    result = SlowResult(slow_clients=clients, held_s=hold_s, requests=0, failures=0)
    assert daemon.session is not None
    await asyncio.sleep(0.5)  # let them connect
    end = time.monotonic() + hold_s
    try:
        while time.monotonic() < end:
            t = time.monotonic()
            try:
                async with daemon.session.get(daemon.base + "/api/v1/health") as r:
                    await r.read()
                    ok = r.status == 200
            except (aiohttp.ClientError, TimeoutError):
                ok = False
            result.requests += 1
            result.failures += 0 if ok else 1
            result.latencies_s.append(time.monotonic() - t)
            await asyncio.sleep(0.05)
    finally:
        stop.set()
        for w in writers:
            w.close()
        for t_ in tasks:
            t_.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return result


@dataclass
class ApiReport:
    schemathesis: SchemathesisResult | None = None
    unauthorized: dict[str, tuple[int, int]] = field(default_factory=dict)
    oversized: dict[str, int] = field(default_factory=dict)
    slow: SlowResult | None = None

    def problems(self) -> list[str]:
        out = []
        if self.schemathesis is not None and not self.schemathesis.passed:
            out.append("schemathesis found issues:\n" + self.schemathesis.summary)
        out += [
            f"{op}: {got} without a valid token" for op, got in self.unauthorized.items() if got != (401, 401)
        ]
        out += [f"{what}: {status}, not 413" for what, status in self.oversized.items() if status != 413]
        if self.slow is not None and self.slow.failures:
            out.append(f"{self.slow.failures} of {self.slow.requests} requests failed beside slow clients")
        return out


async def run_api(
    workdir: Path,
    *,
    examples: int,
    slow: int,
    hold_s: float,
    body_limit: int = 4096,
    phases: str | None = None,
    one_daemon: bool = False,
) -> ApiReport:
    """schemathesis against a daemon without a token, the rest against one with a token; with
    ``one_daemon`` (the quick run) schemathesis also runs on the second, sending the token."""
    report = ApiReport()
    open_dir, token_dir = workdir / "open", workdir / "token"
    for d in (open_dir, token_dir):
        d.mkdir(parents=True, exist_ok=True)
    if not one_daemon:
        plain = DaemonProcess(open_dir, ["--serial", SIM_URL])
        try:
            await plain.start()
            report.schemathesis = await schemathesis(plain.base, open_dir, examples=examples, phases=phases)
        finally:
            await plain.close()
    env = {"SNAPD_HTTP__MAX_BODY_BYTES": str(body_limit)}
    guarded = DaemonProcess(token_dir, ["--serial", SIM_URL], env=env, token="s3cret-token")
    try:
        await guarded.start()
        if one_daemon:
            report.schemathesis = await schemathesis(
                guarded.base, token_dir, examples=examples, token=guarded.token, phases=phases
            )
        report.unauthorized = await unauthorized(guarded)
        report.oversized = await oversized(guarded, body_limit)
        report.slow = await slow_clients(guarded, clients=slow, hold_s=hold_s)
    finally:
        await guarded.close()
    return report
