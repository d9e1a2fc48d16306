"""Fault injection against the real ``snapd run`` process and the simulator (one function each).

Each scenario starts the simulator in this process (``wire.tap_simulator``) and the daemon as a
child process pointed at the simulator's stable symlink, injects its fault during rounds, and
returns a ``FaultResult``: rounds completed, samples sent / received / stored, recovery times.
Counts are parameters, so the quick suite (tests/reliability) and the long one share the code.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import os
import signal
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from benchmarks.reliability.daemon import DaemonProcess
from benchmarks.reliability.ledger import FaultResult, read_store
from benchmarks.reliability.wire import WireTap, tap_simulator
from snapd.formats import write_calibration_toml
from snapd.sim import EmbeddedSimulator, load_scenario
from snapd.sim.faults import Dead, Fault, RadioLoss
from snapd.sim.scenario import Scenario

SCENARIO = "paper-exp1"
SENSORS = 5


@dataclass
class Rig:
    sim: EmbeddedSimulator
    tap: WireTap
    daemon: DaemonProcess


def scenario_with(*faults: Fault) -> Scenario:
    """paper-exp1 with extra faults."""
    base = load_scenario(SCENARIO)
    return dataclasses.replace(base, faults=base.faults + faults)


@contextlib.asynccontextmanager
async def rig(
    workdir: Path,
    scenario: str | Scenario = SCENARIO,
    *,
    seed: int = 7,
    byte_noise: float = 0.0,
    env: dict[str, str] | None = None,
    sensors: int = SENSORS,
    state_dir: Path | None = None,
) -> AsyncIterator[Rig]:
    """The simulator (tapped) and a started daemon that discovered ``sensors`` sensors."""
    os.makedirs(workdir, exist_ok=True)
    sim, tap = await tap_simulator(scenario, link_dir=workdir / "dev", seed=seed, byte_noise=byte_noise)
    daemon: DaemonProcess | None = None
    try:
        calibration = workdir / "calibration.toml"
        write_calibration_toml(calibration, sim.calibration)
        args = ["--serial", sim.device_path, "--calibration", str(calibration)]
        daemon = DaemonProcess(workdir, args, env=env, state_dir=state_dir)
        await daemon.start()
        await daemon.wait_for("/api/v1/nodes", lambda b: len(b["nodes"]) >= sensors, timeout_s=120)
        yield Rig(sim, tap, daemon)
    finally:
        if daemon is not None:
            await daemon.close()
        await sim.close()


async def samples_at_least(daemon: DaemonProcess, round_id: int, n: int, timeout_s: float = 60.0) -> Any:
    """The round once it stored ``n`` samples (or ended): the moment to inject a mid-round fault."""
    return await daemon.wait_for(
        f"/api/v1/rounds/{round_id}",
        lambda r: r["progress"]["samples"] >= n or r["state"] in ("complete", "failed", "stopped"),
        timeout_s=timeout_s,
    )


def tally(result: FaultResult, ended: dict[str, Any]) -> None:
    """Count an ended round in the result's rounds started, complete and failed."""
    result.rounds_started += 1
    if ended["state"] == "complete":
        result.rounds_complete += 1
    elif ended["state"] == "failed":
        result.rounds_failed += 1


async def finish(
    result: FaultResult, r: Rig, t0: float, *, lifetime_rounds: set[int] | None = None
) -> FaultResult:
    """received from the daemon's counter, then stored and checks from the file."""
    metrics = await r.daemon.metrics()
    result.received = int(metrics.get("snapd_samples_total", 0))
    result.settle(r.tap, read_store(r.daemon.state_dir), lifetime_rounds=lifetime_rounds)
    result.wall_s = time.monotonic() - t0
    return result


async def rounds_with(
    r: Rig,
    result: FaultResult,
    rounds: int,
    *,
    polls: int,
    during: Callable[[int], Awaitable[None]] | None = None,
    round_timeout_s: float = 120.0,
) -> None:
    """``rounds`` rounds one after another; ``during(round_id)`` runs inside each."""
    for _ in range(rounds):
        started = await r.daemon.start_round(polls, timeout_s=round_timeout_s)
        if during is not None:
            await during(started["id"])
        tally(result, await r.daemon.wait_round(started["id"], timeout_s=round_timeout_s))


async def unplug(workdir: Path, *, count: int, polls: int = 10, down_s: float = 0.3) -> FaultResult:
    """The relay unplugged mid-round and plugged back, ``count`` times (one per round).

    Recovery: from plug() until the daemon's health says the link is up again.
    """
    result = FaultResult("relay unplugged and plugged back", notes=[f"{count}x, {down_s} s out"])
    t0 = time.monotonic()
    async with rig(workdir, seed=11) as r:

        async def pull(round_id: int) -> None:
            await samples_at_least(r.daemon, round_id, 20)
            r.sim.unplug()
            await r.daemon.wait_for("/api/v1/health", lambda h: h["link"] == "down", timeout_s=20)
            await asyncio.sleep(down_s)
            t = time.monotonic()
            await r.sim.plug()
            await r.daemon.wait_for("/api/v1/health", lambda h: h["link"] == "up", timeout_s=30, poll_s=0.01)
            result.recover_s.append(time.monotonic() - t)

        await rounds_with(r, result, count, polls=polls, during=pull)
        return await finish(result, r, t0)


async def sigkill(workdir: Path, *, count: int, polls: int = 40) -> FaultResult:
    """SIGKILL of the daemon mid-round, then a restart on the same state, ``count`` times; then a
    clean round. Recovery: from the kill until health answers and the sensors are rediscovered.

    Checked: every sample the API showed stored before a kill is still there after it; the cut
    round is ``failed`` with reason ``restarted``. ``received`` covers the last lifetime only.
    """
    result = FaultResult("SIGKILL mid-round, restart", notes=[f"{count}x"])
    t0 = time.monotonic()
    async with rig(workdir, seed=13) as r:
        lost_before = 0
        for _ in range(count):
            started = await r.daemon.start_round(polls)
            seen = await samples_at_least(r.daemon, started["id"], 30)
            shown = int(seen["progress"]["samples"])
            r.daemon.kill(signal.SIGKILL)
            t = time.monotonic()
            await r.daemon.start()
            await r.daemon.wait_for("/api/v1/nodes", lambda b: len(b["nodes"]) >= SENSORS, timeout_s=60)
            result.recover_s.append(time.monotonic() - t)
            cut = await r.daemon.wait_round(started["id"], timeout_s=10)
            tally(result, cut)
            if cut["state"] != "failed" or cut.get("reason") != "restarted":
                result.notes.append(f"round {cut['id']} after a kill: {cut['state']} {cut.get('reason')}")
            status, page = await r.daemon.get(f"/api/v1/measurements?round={started['id']}&limit=1")
            if status != 200 or int(page["total"]) < shown:
                lost_before += 1
        result.checks["every sample shown stored before a kill is kept"] = lost_before == 0
        final = await r.daemon.start_round(10)
        tally(result, await r.daemon.wait_round(final["id"]))
        # Samples in flight at a kill (sent, not yet committed) are lost by design: the relay does
        # not acknowledge reports. Counted (sent - stored), not a failure.
        return await finish(result, r, t0, lifetime_rounds={int(final["wire_id"])})


async def noise(workdir: Path, *, byte_noise: float, rounds: int, polls: int = 10) -> FaultResult:
    """Line noise: ``byte_noise`` of the bytes on the serial line corrupted (both directions)."""
    result = FaultResult(f"line noise {byte_noise:.0%} of bytes", notes=[f"{rounds} rounds"])
    t0 = time.monotonic()
    # Discovery under heavy noise may not hear every sensor: three are enough for a round.
    async with rig(workdir, seed=17, byte_noise=byte_noise, sensors=3) as r:
        await rounds_with(r, result, rounds, polls=polls, round_timeout_s=300)
        done = await finish(result, r, t0)
        done.notes.append(f"{r.tap.corrupted_bytes} bytes corrupted")
        return done


async def radio_loss(workdir: Path, *, prob: float, rounds: int, polls: int = 10) -> FaultResult:
    """Extra radio loss of ``prob`` on every frame between the sensors."""
    result = FaultResult(f"radio loss {prob:.0%}", notes=[f"{rounds} rounds"])
    t0 = time.monotonic()
    # Discovery under loss may miss a sensor (its ANNOUNCE lost): three are enough for a round.
    async with rig(workdir, scenario_with(RadioLoss(prob=prob)), seed=19, sensors=3) as r:
        await asyncio.sleep(1.0)  # the rest of the discovery window
        _, found = await r.daemon.get("/api/v1/nodes")
        result.notes.append(f"{len(found['nodes'])} sensors discovered")
        await rounds_with(r, result, rounds, polls=polls, round_timeout_s=300)
        return await finish(result, r, t0)


async def dead_sensors(workdir: Path, *, rounds: int, polls: int = 10) -> FaultResult:
    """Sensor 3 dead from the start; sensor 4 killed mid-round (in the first round)."""
    result = FaultResult("dead sensor 3, sensor 4 dies mid-round", notes=[f"{rounds} rounds"])
    t0 = time.monotonic()
    async with rig(workdir, scenario_with(Dead(node=3)), seed=23, sensors=SENSORS - 1) as r:
        killed = False

        async def die(round_id: int) -> None:
            nonlocal killed
            if killed:
                return
            await samples_at_least(r.daemon, round_id, 10)
            r.sim.network.kill(4)
            killed = True

        await rounds_with(r, result, rounds, polls=polls, during=die, round_timeout_s=300)
        status, last = await r.daemon.get("/api/v1/rounds")
        if status == 200:
            failed = sorted({n for rd in last["rounds"] for n in rd["progress"]["failed_nodes"]})
            result.notes.append(f"failed nodes {failed}")
        return await finish(result, r, t0)


async def silent_relay(workdir: Path, *, silent_s: float = 5.0) -> FaultResult:
    """A relay that answers nothing (a pty nobody reads), then the real one behind the same path.

    The daemon must stay up and answer; a round asked for meanwhile stays ``pending`` (it cannot
    run without sensors) and runs once the relay answers. Recovery: from the silent relay's port
    closing (the daemon sees EOF and reopens the path, now the simulator's) until the sensors
    are discovered.
    """
    result = FaultResult("relay that answers nothing", notes=[f"{silent_s:.0f} s silent"])
    t0 = time.monotonic()
    os.makedirs(workdir, exist_ok=True)
    link = workdir / "relay"
    master, slave = os.openpty()
    os.symlink(os.ttyname(slave), link)
    sim, tap = await tap_simulator(SCENARIO, link_dir=workdir / "dev", seed=29)
    calibration = workdir / "calibration.toml"
    write_calibration_toml(calibration, sim.calibration)
    daemon = DaemonProcess(workdir, ["--serial", str(link), "--calibration", str(calibration)])
    loop = asyncio.get_running_loop()
    loop.add_reader(master, lambda: os.read(master, 4096))
    closed = False
    try:
        await daemon.start()
        status, body = await daemon.post("/api/v1/rounds", {"polls": 5})
        await asyncio.sleep(silent_s)
        health_status, health = await daemon.get("/api/v1/health")
        _, waiting = await daemon.get(f"/api/v1/rounds/{body['id']}") if status == 202 else (0, {})
        result.notes.append(
            f"while silent: POST {status}, round {waiting.get('state')}, health {health_status}"
            f" link {health.get('link')}"
        )
        result.checks["the daemon answers while the relay is silent"] = health_status == 200
        os.replace(_symlink_tmp(link, sim.device_path), link)
        t = time.monotonic()
        loop.remove_reader(master)
        os.close(master)
        os.close(slave)
        closed = True
        await daemon.wait_for("/api/v1/nodes", lambda b: len(b["nodes"]) >= SENSORS, timeout_s=60)
        result.recover_s.append(time.monotonic() - t)
        r = Rig(sim, tap, daemon)
        if status == 202:  # the round asked for while silent runs once the relay answers
            tally(result, await daemon.wait_round(body["id"], timeout_s=120))
        await rounds_with(r, result, 1, polls=5)
        return await finish(result, r, t0)
    finally:
        if not closed:
            loop.remove_reader(master)
            os.close(master)
            os.close(slave)
        await daemon.close()
        await sim.close()


def _symlink_tmp(link: Path, target: str) -> Path:
    tmp = link.with_name(link.name + ".new")
    with contextlib.suppress(FileNotFoundError):
        tmp.unlink()
    tmp.symlink_to(target)
    return tmp
