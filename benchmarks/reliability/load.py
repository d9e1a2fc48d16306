"""Load: concurrent HTTP clients against the real daemon while continuous rounds run.

Measured: request latencies (p50, p99, max), failures, the daemon's RSS growth from the end of a
warm-up to the end of the run, and "rotation deadlines missed": sweeps whose ACTIVE_DONE did not
come in time or whose SET_ACTIVE went unanswered (the daemon's ``set_active_resends`` and
``node_failures`` counters, which stay at 0 on this clean simulated network without load).
"""

from __future__ import annotations

import asyncio
import random
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

import aiohttp

from benchmarks.reliability.daemon import rss_bytes
from benchmarks.reliability.faults import finish, rig
from benchmarks.reliability.ledger import FaultResult

PATHS = (
    "/api/v1/health",
    "/api/v1/nodes",
    "/api/v1/positions",
    "/api/v1/rounds",
    "/metrics",
    "/api/v1/query/nearest?x=1&y=1",
    "/api/v1/query/within?x=2&y=2&r=3",
    "/api/v1/calibration",
    "/openapi.json",
)
MISS_COUNTERS = ("snapd_set_active_resends_total", "snapd_node_failures_total")


@dataclass
class LoadResult:
    clients: int
    duration_s: float
    requests: int = 0
    failures: int = 0
    statuses: dict[int, int] = field(default_factory=dict)
    latencies_s: list[float] = field(default_factory=list)
    rss_start: int = 0
    rss_end: int = 0
    rss_max: int = 0
    deadlines_missed: int = 0
    rounds: FaultResult | None = None

    def quantile(self, q: float) -> float:
        if not self.latencies_s:
            return 0.0
        ordered = sorted(self.latencies_s)
        return ordered[min(len(ordered) - 1, int(q * len(ordered)))]

    @property
    def growth(self) -> float:
        return (self.rss_end - self.rss_start) / self.rss_start if self.rss_start else 0.0

    def problems(self) -> list[str]:
        out = []
        if self.failures:
            out.append(f"{self.failures} of {self.requests} requests failed")
        if self.deadlines_missed:
            out.append(f"{self.deadlines_missed} rotation deadlines missed")
        if self.growth >= 0.10:
            out.append(f"RSS grew {self.growth:.1%}")
        if self.rounds is not None:
            out += self.rounds.problems()
        return out

    def summary(self) -> str:
        return (
            f"{self.clients} clients x {self.duration_s:.0f} s: {self.requests} requests"
            f" ({self.requests / self.duration_s:.0f}/s), {self.failures} failed;"
            f" latency p50 {statistics.median(self.latencies_s or [0.0]) * 1000:.0f} ms,"
            f" p99 {self.quantile(0.99) * 1000:.0f} ms, max {max(self.latencies_s or [0.0]) * 1000:.0f} ms;"
            f" RSS {self.rss_start / 2**20:.1f} -> {self.rss_end / 2**20:.1f} MiB ({self.growth:+.1%});"
            f" deadlines missed {self.deadlines_missed}"
        )


async def load(workdir: Path, *, clients: int, duration_s: float, warmup_s: float = 5.0) -> LoadResult:
    """``clients`` concurrent clients for ``warmup_s + duration_s`` while continuous rounds run."""
    result = LoadResult(clients=clients, duration_s=duration_s)
    t0 = time.monotonic()
    # The shipped relay and serial timeouts (config/snapd.toml), not the tests' 3x tighter ones:
    # a deadline missed here must be the load's doing, not a test setting's.
    shipped = {"SNAPD_RELAY__ANSWER_TIMEOUT_S": "1.0", "SNAPD_SERIAL__ACK_TIMEOUT_S": "0.25"}
    async with rig(workdir, seed=31, env=shipped) as r:
        before = await r.daemon.metrics()
        status, started = await r.daemon.post("/api/v1/rounds", {"polls": 10, "continuous": True})
        if status != 202:
            raise RuntimeError(f"POST continuous round: {status} {started!r}")
        measuring = False
        stop = asyncio.Event()
        connector = aiohttp.TCPConnector(limit=clients)
        timeout = aiohttp.ClientTimeout(total=30)

        async def client(k: int, session: aiohttp.ClientSession) -> None:
            rng = random.Random(k)
            while not stop.is_set():
                path = rng.choice(PATHS)
                t = time.monotonic()
                try:
                    async with session.get(r.daemon.base + path) as resp:
                        await resp.read()
                        code = resp.status
                except (aiohttp.ClientError, TimeoutError):
                    code = 0
                if measuring:
                    result.requests += 1
                    result.statuses[code] = result.statuses.get(code, 0) + 1
                    result.failures += 0 if code == 200 else 1
                    result.latencies_s.append(time.monotonic() - t)

        async with aiohttp.ClientSession(connector=connector, timeout=timeout) as session:
            tasks = [asyncio.create_task(client(k, session)) for k in range(clients)]
            try:
                await asyncio.sleep(warmup_s)
                measuring = True
                result.rss_start = rss_bytes(r.daemon.pid)
                end = time.monotonic() + duration_s
                while time.monotonic() < end:
                    await asyncio.sleep(1.0)
                    result.rss_max = max(result.rss_max, rss_bytes(r.daemon.pid))
                result.rss_end = rss_bytes(r.daemon.pid)
                measuring = False
            finally:
                stop.set()
                await asyncio.gather(*tasks, return_exceptions=True)
        # The series' current round is the one to stop; then wait until no round runs, so that
        # no sample is between the daemon's counter and the store when both are read.
        _, health = await r.daemon.get("/api/v1/health")
        current = health.get("round") or started["id"]
        await r.daemon.post(f"/api/v1/rounds/{current}/stop")
        await r.daemon.wait_for("/api/v1/health", lambda h: h["round"] is None, timeout_s=60)
        after = await r.daemon.metrics()
        result.deadlines_missed = int(sum(after.get(c, 0) - before.get(c, 0) for c in MISS_COUNTERS))
        rounds = FaultResult(f"{clients} clients for {duration_s:.0f} s, continuous rounds")
        _, listing = await r.daemon.get("/api/v1/rounds")
        for rd in listing["rounds"]:
            rounds.rounds_started += 1
            rounds.rounds_complete += rd["state"] == "complete"
            rounds.rounds_failed += rd["state"] == "failed"
        result.rounds = await finish(rounds, r, t0)
    return result
