"""``GET /api/v1/positions`` under 100 concurrent clients while rounds run, against a bare handler.

Starts the real daemon (``snapd run`` on the embedded simulated network, whose continuous rounds
keep the estimator streaming) and, in the same run, a bare aiohttp server that answers the same
path with a fixed copy of the daemon's positions JSON (no middleware, no models, no service).
Both run as separate processes; this process is the load: ``--clients`` tasks, each with its own
connection, request in a loop. The two servers are measured in alternating slices of
``--slice-seconds`` (``--slices`` of each), so that the load of a shared machine, which drifts on
the scale of seconds, weighs on both alike; throughput is the total over all slices, latency
percentiles are over every request.
Target (issue 5): the daemon's throughput at least 0.8x the bare handler's.

Run: ``python -m benchmarks.http_positions [--clients 100] [--slices 20] [--slice-seconds 1]``
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import aiohttp

TARGET_RATIO = 0.8
PATH = "/api/v1/positions"

_BARE = """
import sys
from aiohttp import web
body = open(sys.argv[2], "rb").read()
async def positions(request):
    return web.Response(body=body, content_type="application/json")
app = web.Application()
app.router.add_get("/api/v1/positions", positions)
web.run_app(app, host="127.0.0.1", port=int(sys.argv[1]), access_log=None, print=None)
"""


@dataclass(frozen=True, slots=True)
class Load:
    requests: int
    errors: int
    seconds: float
    latencies_s: list[float]

    @property
    def throughput(self) -> float:
        return self.requests / self.seconds

    def percentile(self, q: float) -> float:
        ordered = sorted(self.latencies_s)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else float("nan")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


async def _wait_ready(url: str, timeout_s: float = 60.0) -> bytes:
    deadline = time.monotonic() + timeout_s
    async with aiohttp.ClientSession() as session:
        while True:
            with contextlib.suppress(aiohttp.ClientError, OSError):
                async with session.get(url) as answer:
                    if answer.status == 200:
                        return await answer.read()
            if time.monotonic() > deadline:
                raise SystemExit(f"{url} did not answer within {timeout_s} s")
            await asyncio.sleep(0.2)


async def _load(url: str, clients: int, seconds: float) -> Load:
    latencies: list[float] = []
    errors = 0
    stop_at = time.monotonic() + seconds

    async def client(session: aiohttp.ClientSession) -> None:
        nonlocal errors
        while time.monotonic() < stop_at:
            start = time.perf_counter()
            try:
                async with session.get(url) as answer:
                    await answer.read()
                    if answer.status != 200:
                        errors += 1
                        continue
            except (aiohttp.ClientError, OSError):
                errors += 1
                continue
            latencies.append(time.perf_counter() - start)

    connector = aiohttp.TCPConnector(limit=0, force_close=False)
    async with aiohttp.ClientSession(connector=connector) as session:
        began = time.monotonic()
        await asyncio.gather(*(client(session) for _ in range(clients)))
        took = time.monotonic() - began
    return Load(len(latencies), errors, took, latencies)


async def _stop(proc: asyncio.subprocess.Process) -> None:
    if proc.returncode is None:
        proc.send_signal(signal.SIGTERM)
        try:
            await asyncio.wait_for(proc.wait(), timeout=20)
        except TimeoutError:
            proc.kill()
            await proc.wait()


async def run(clients: int, slices: int, slice_s: float) -> int:
    with tempfile.TemporaryDirectory(prefix="snapd-bench-") as tmp:
        daemon_port, bare_port = _free_port(), _free_port()
        env = {**os.environ, "SNAPD_LOG__LEVEL": "warning"}
        command = (sys.executable, "-m", "snapd.cli", "run", "--listen", f"127.0.0.1:{daemon_port}")
        daemon = await asyncio.create_subprocess_exec(
            *command, "--state-dir", tmp, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        bare: asyncio.subprocess.Process | None = None
        try:
            daemon_url = f"http://127.0.0.1:{daemon_port}{PATH}"
            await _wait_ready(daemon_url)
            await asyncio.sleep(3.0)  # let the first round start streaming positions
            body = Path(tmp) / "positions.json"
            body.write_bytes(await _wait_ready(daemon_url))
            bare = await asyncio.create_subprocess_exec(
                sys.executable, "-c", _BARE, str(bare_port), str(body)
            )
            bare_url = f"http://127.0.0.1:{bare_port}{PATH}"
            await _wait_ready(bare_url)
            results: dict[str, list[Load]] = {"bare": [], "daemon": []}
            for url in (bare_url, daemon_url):
                await _load(url, clients, 1.0)  # warm up connections and caches
            for _ in range(slices):
                for name, url in (("bare", bare_url), ("daemon", daemon_url)):
                    results[name].append(await _load(url, clients, slice_s))
            state = await _wait_ready(f"http://127.0.0.1:{daemon_port}/api/v1/health")
        finally:
            if bare is not None:
                await _stop(bare)
            await _stop(daemon)
    print(f"{clients} concurrent clients, {slices} alternating slices of {slice_s:g} s per server")
    print(f"daemon health after the runs: {state.decode()[:120]}")
    print(f"{'server':8} {'req/s':>9} {'p50 ms':>8} {'p99 ms':>8} {'errors':>7}")
    throughput: dict[str, float] = {}
    for name, loads in results.items():
        total = Load(
            sum(x.requests for x in loads),
            sum(x.errors for x in loads),
            sum(x.seconds for x in loads),
            [t for x in loads for t in x.latencies_s],
        )
        throughput[name] = total.throughput
        print(
            f"{name:8} {total.throughput:9.0f} {total.percentile(0.5) * 1e3:8.1f}"
            f" {total.percentile(0.99) * 1e3:8.1f} {total.errors:7d}"
        )
    ratio = throughput["daemon"] / throughput["bare"]
    verdict = "meets" if ratio >= TARGET_RATIO else "MISSES"
    print(f"daemon / bare throughput: {ratio:.2f} ({verdict} the {TARGET_RATIO}x target)")
    return 0 if ratio >= TARGET_RATIO else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--clients", type=int, default=100)
    parser.add_argument("--slices", type=int, default=20)
    parser.add_argument("--slice-seconds", type=float, default=1.0)
    args = parser.parse_args()
    return asyncio.run(run(args.clients, args.slices, args.slice_seconds))


if __name__ == "__main__":
    raise SystemExit(main())
