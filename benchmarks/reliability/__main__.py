"""``python -m benchmarks.reliability [--quick] [--only SECTION,...] [--json FILE]``

Runs the reliability suite against the real daemon and prints docs/reliability.md's tables.
Default: the long runs (20 unplugs, 20 SIGKILLs, 10^6 fuzz inputs per target, 100 clients for
60 s, ...); ``--quick``: the small version that tests/reliability runs in CI. Exit 1 if any rule
was broken (the problems are printed last).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

from benchmarks.reliability import api, faults, fuzz, hardening, load, storage
from benchmarks.reliability.ledger import HEADER, FaultResult, markdown_table

SECTIONS = ("faults", "storage", "fuzz", "api", "load", "hardening")


@dataclasses.dataclass(frozen=True)
class Budget:
    unplugs: int
    kills: int
    noise_rounds: int
    loss_rounds: int
    dead_rounds: int
    silent_s: float
    fuzz_inputs: int
    trace_memory: bool
    examples: int
    slow_clients: int
    slow_hold_s: float
    load_clients: int
    load_s: float


QUICK = Budget(3, 3, 1, 1, 1, 3.0, 10_000, True, 3, 20, 3.0, 20, 5.0)
LONG = Budget(20, 20, 5, 5, 3, 10.0, 1_000_000, False, 100, 200, 30.0, 100, 60.0)


def _print(*parts: Any) -> None:
    print(*parts, flush=True)


async def run_faults(work: Path, b: Budget, problems: list[str], out: dict[str, Any]) -> None:
    scenarios: list[tuple[str, Callable[[], Awaitable[FaultResult]]]] = [
        ("unplug", lambda: faults.unplug(work / "unplug", count=b.unplugs)),
        ("sigkill", lambda: faults.sigkill(work / "sigkill", count=b.kills)),
        ("noise1", lambda: faults.noise(work / "noise1", byte_noise=0.01, rounds=b.noise_rounds)),
        ("noise10", lambda: faults.noise(work / "noise10", byte_noise=0.10, rounds=b.noise_rounds)),
        ("loss30", lambda: faults.radio_loss(work / "loss30", prob=0.30, rounds=b.loss_rounds)),
        ("dead", lambda: faults.dead_sensors(work / "dead", rounds=b.dead_rounds)),
        ("silent", lambda: faults.silent_relay(work / "silent", silent_s=b.silent_s)),
    ]
    await _table(scenarios, problems, out)


async def run_storage(work: Path, b: Budget, problems: list[str], out: dict[str, Any]) -> None:
    scenarios: list[tuple[str, Callable[[], Awaitable[FaultResult]]]] = [
        ("full", lambda: storage.full_disk(work / "full")),
        ("readonly", lambda: storage.read_only(work / "readonly")),
    ]
    await _table(scenarios, problems, out)


async def _table(
    scenarios: list[tuple[str, Callable[[], Awaitable[FaultResult]]]],
    problems: list[str],
    out: dict[str, Any],
) -> None:
    rows = []
    for key, run in scenarios:
        _print(f"... {key}")
        try:
            result = await run()
        except (RuntimeError, TimeoutError, OSError) as err:  # one scenario's failure, not the run's
            result = FaultResult(key, notes=[f"did not finish: {type(err).__name__}: {str(err)[:300]}"])
            result.checks["the scenario finished"] = False
        rows.append(result.row())
        problems += [f"{result.name}: {p}" for p in result.problems()]
        out[key] = dataclasses.asdict(result)
        _print(markdown_table(HEADER, [result.row()]))
    _print("\n" + markdown_table(HEADER, rows) + "\n")


def run_fuzz(b: Budget, problems: list[str], out: dict[str, Any], targets: str | None) -> None:
    header = [
        "target",
        "inputs",
        "rejected (documented error)",
        "escaped",
        "hangs",
        "slowest s",
        "memory growth",
        "wall s",
    ]
    rows = []
    wanted = targets.split(",") if targets else None
    for r in fuzz.fuzz_all(b.fuzz_inputs, seed=1, trace_memory=b.trace_memory, only=wanted):
        rows.append(
            [
                r.target,
                str(r.inputs),
                str(r.rejected),
                str(r.escapes),
                str(r.hangs),
                f"{r.slowest_s:.3f}",
                f"{r.growth / 1024:+.0f} KiB ({r.memory})",
                f"{r.wall_s:.0f}",
            ]
        )
        problems += [f"fuzz {r.target}: {p}" for p in r.problems(memory_slack=MEMORY_SLACK)]
        out[r.target] = dataclasses.asdict(r)
        _print(markdown_table(header, [rows[-1]]))
    _print("\n" + markdown_table(header, rows) + "\n")


MEMORY_SLACK = 2 << 20
"""Bytes a fuzz target's memory may grow after its first tenth (allocator and cache noise)."""


async def run_api(work: Path, b: Budget, problems: list[str], out: dict[str, Any]) -> None:
    report = await api.run_api(work / "api", examples=b.examples, slow=b.slow_clients, hold_s=b.slow_hold_s)
    st = report.schemathesis
    assert st is not None
    assert report.slow is not None
    _print(f"schemathesis: {st.cases} test cases, exit {st.exit_code}")
    for op, got in report.unauthorized.items():
        _print(f"no token / wrong token: {op}: {got}")
    for what, status in report.oversized.items():
        _print(f"oversized body: {what}: {status}")
    s = report.slow
    _print(
        f"slow clients: {s.slow_clients} for {s.held_s:.0f} s; {s.requests} health requests beside them,"
        f" {s.failures} failed, p50 {s.p50_s * 1000:.0f} ms, max {s.max_s * 1000:.0f} ms"
    )
    problems += [f"api: {p}" for p in report.problems()]
    out["api"] = dataclasses.asdict(report)


async def run_load(work: Path, b: Budget, problems: list[str], out: dict[str, Any]) -> None:
    result = await load.load(work / "load", clients=b.load_clients, duration_s=b.load_s)
    _print("load: " + result.summary())
    if result.rounds is not None:
        _print(markdown_table(HEADER, [result.rounds.row()]))
    problems += [f"load: {p}" for p in result.problems()]
    data = dataclasses.asdict(result)
    data.pop("latencies_s")
    data["p99_s"] = result.quantile(0.99)
    out["load"] = data


def run_hardening(problems: list[str], out: dict[str, Any]) -> None:
    h = hardening.analyze()
    if h is None:
        _print("hardening: systemd-analyze is not installed (skipped)")
        return
    _print(f"systemd-analyze security --offline=yes: {h.score} {h.verdict}")
    for e in h.exposures:
        _print(f"  {e.setting} ({e.weight}): {e.why or 'NO REASON RECORDED'}")
        if not e.why:
            problems.append(f"hardening: {e.setting} is exposed without a recorded reason")
    out["hardening"] = dataclasses.asdict(h)


async def main_async(args: argparse.Namespace, out: dict[str, Any]) -> int:
    budget = QUICK if args.quick else LONG
    only = set(args.only.split(",")) if args.only else set(SECTIONS)
    unknown = only - set(SECTIONS)
    if unknown:
        _print(f"unknown section(s) {', '.join(sorted(unknown))}; choose from {', '.join(SECTIONS)}")
        return 2
    work = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="snapd-reliability-"))
    _print(f"reliability ({'quick' if args.quick else 'long'}), work in {work}")
    problems: list[str] = []
    out["budget"] = dataclasses.asdict(budget)
    t0 = time.monotonic()
    if "faults" in only:
        await run_faults(work, budget, problems, out)
    if "storage" in only:
        await run_storage(work, budget, problems, out)
    if "fuzz" in only:
        run_fuzz(budget, problems, out, args.fuzz_targets)
    if "api" in only:
        await run_api(work, budget, problems, out)
    if "load" in only:
        await run_load(work, budget, problems, out)
    if "hardening" in only:
        run_hardening(problems, out)
    _print(f"total {time.monotonic() - t0:.0f} s")
    for p in problems:
        _print("PROBLEM: " + p)
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.reliability", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="the small budget CI runs")
    parser.add_argument("--only", metavar="SECTIONS", help=f"comma-separated: {','.join(SECTIONS)}")
    parser.add_argument(
        "--fuzz-targets",
        metavar="NAMES",
        help="comma-separated: frames,csv,calibration,config,bodies (default all)",
    )
    parser.add_argument("--json", metavar="FILE", help="also write every figure as JSON")
    parser.add_argument(
        "--workdir", metavar="DIR", help="where daemons keep state and logs (default: a temp dir)"
    )
    args = parser.parse_args(argv)
    out: dict[str, Any] = {}
    code = asyncio.run(main_async(args, out))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str), encoding="utf-8")
    return code


if __name__ == "__main__":
    sys.exit(main())
