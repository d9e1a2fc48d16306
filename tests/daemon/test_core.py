"""The daemon in-process on the embedded simulated network: the watchdog's condition, reload, truth."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import aiohttp
import pytest

from snapd.config import Settings, load_settings
from snapd.daemon.core import Daemon
from snapd.errors import InputFileError
from snapd.estimator import LocateOptions
from snapd.formats import write_calibration_toml
from snapd.sim import load_scenario
from snapd.store.database import Store
from snapd.wire.link import LinkState
from tests.e2e.proc import FAST_ENV, free_port
from tests.fakes.harness import wait_until
from tests.timeouts import scaled

SIM_URL = "sim://paper-exp1?time_scale=20&seed=5"


def _settings(tmp_path: Path, **overrides: object) -> Settings:
    base: dict[str, object] = {
        "serial.url": SIM_URL,
        "http.listen": f"127.0.0.1:{free_port()}",
        "store.state_dir": str(tmp_path / "state"),
    }
    return load_settings(None, env=FAST_ENV, overrides={**base, **overrides})


@pytest.fixture
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    d = Daemon(_settings(tmp_path))
    await d.start()
    try:
        yield d
    finally:
        await d.stop()


async def _known(d: Daemon, count: int) -> None:
    await wait_until(lambda: len(d.rotation.nodes) >= count, 20.0)


async def test_alive_while_every_task_runs_and_not_after_one_dies(daemon: Daemon) -> None:
    await _known(daemon, 5)
    assert daemon.alive()
    assert daemon.status_line().startswith("link up, 5 sensors")
    # a task dead of a bug: the watchdog must stop pinging (a pulled cable would not do this)
    task = daemon._discovery._task if daemon._discovery is not None else None
    assert task is not None

    async def boom() -> None:
        raise RuntimeError("a bug")

    failing = asyncio.create_task(boom())
    with pytest.raises(RuntimeError):
        await failing
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert daemon._discovery is not None
    daemon._discovery._task = failing
    assert not daemon.alive()


async def test_alive_with_the_cable_pulled(daemon: Daemon) -> None:
    await _known(daemon, 5)
    assert daemon.sim is not None
    daemon.sim.unplug()
    await wait_until(lambda: daemon.link.state is LinkState.DOWN, 10.0)
    health = await daemon.health()
    assert health.link == "down"
    assert health.link_reason is not None  # why: the simulator's unplug, as the link saw it
    assert daemon.alive()  # a link down is not a reason to be restarted
    await daemon.sim.plug()
    await wait_until(lambda: daemon.link.state is LinkState.UP, 20.0)
    assert (await daemon.health()).link_reason is None


async def test_health_says_why_a_port_that_cannot_be_opened_is_down(tmp_path: Path) -> None:
    d = Daemon(_settings(tmp_path, **{"serial.url": str(tmp_path / "ttyNOPE")}))
    await d.start()
    try:
        health = await d.health()
        assert health.link == "down"
        assert health.link_reason is not None
        assert health.link_reason.startswith("cannot open: ")
        assert "ttyNOPE" in health.link_reason
    finally:
        await d.stop()


async def test_reload_applies_settings_and_a_bad_file_changes_nothing(daemon: Daemon, tmp_path: Path) -> None:
    fresh = _settings(tmp_path, **{"round.polls": 7})
    daemon.reload(fresh)
    assert daemon.scheduler.settings.polls == 7
    missing = _settings(tmp_path, **{"round.polls": 9, "estimator.calibration": str(tmp_path / "nope.toml")})
    with pytest.raises(InputFileError, match=r"nope\.toml"):
        daemon.reload(missing)
    assert daemon.scheduler.settings.polls == 7
    assert daemon.settings is fresh
    cal = tmp_path / "cal.toml"
    scenario = load_scenario("paper-exp1").calibration
    write_calibration_toml(cal, scenario)
    daemon.reload(_settings(tmp_path, **{"estimator.calibration": str(cal)}))
    assert daemon.tracker.calibration == scenario
    # The solver's choices too: the next round's batch solve and stream take them.
    daemon.reload(_settings(tmp_path, **{"estimator.start": "mds", "estimator.huber_k": "none"}))
    assert daemon.tracker.settings.locate_options() == LocateOptions(start="mds", huber_k=None)


async def test_truth_is_the_simulators(daemon: Daemon) -> None:
    truth = await daemon.truth()
    assert truth is not None
    assert {(a.id, a.x, a.y) for a in truth} == {
        (i, x, y) for i, (x, y) in load_scenario("paper-exp1").truth().items()
    }


async def test_rounds_and_samples_page_over_http_and_bad_cursors_are_422(daemon: Daemon) -> None:
    """The real store behind the API: every stored round once, newest first; a cursor beyond
    SQLite's integers is the client's mistake (422), not an overflow in the store (500)."""
    for _ in range(5):
        await daemon.store.call(Store.create_round, polls=3, give_up=1)
    assert daemon.bound is not None
    base = f"http://127.0.0.1:{daemon.bound[1]}/api/v1"
    seen: list[int] = []
    async with aiohttp.ClientSession() as session:
        url: str | None = f"{base}/rounds?limit=2"
        while url is not None:
            async with session.get(url) as answer:
                page = await answer.json()
            assert page["total"] == 5
            seen += [r["id"] for r in page["rounds"]]
            url = None if page["next"] is None else f"{base}/rounds?limit=2&after={page['next']}"
        assert seen == [5, 4, 3, 2, 1]
        for path in ("measurements?round=1&after=9999999999999999999", "rounds?limit=100000"):
            async with session.get(f"{base}/{path}") as answer:
                assert answer.status == 422, path


async def test_a_round_over_channels_through_the_api(tmp_path: Path) -> None:
    """POST /api/v1/rounds with channels: each pass on its channel, the channel in progress, in
    the events and in the measurements, the round's wire ids one per pass, home at the end."""
    d = Daemon(_settings(tmp_path, **{"serial.url": "sim://lab-2g4?time_scale=20&seed=2"}))
    await d.start()
    try:
        await _known(d, 10)
        assert d.bound is not None
        base = f"http://127.0.0.1:{d.bound[1]}/api/v1"
        channels_seen: set[int] = set()
        async with aiohttp.ClientSession() as session:
            async with session.post(f"{base}/rounds", json={"polls": 2, "channels": [26, 11, 11]}) as answer:
                assert answer.status == 422  # a channel twice
            async with session.post(f"{base}/rounds", json={"polls": 2, "channels": [0]}) as answer:
                assert answer.status == 422
            async with session.post(f"{base}/rounds", json={"polls": 2, "channels": [26, 20]}) as answer:
                assert answer.status == 202, await answer.text()
                started = await answer.json()
            assert started["channels"] == [26, 20]

            async def done() -> dict[str, object]:
                async with session.get(f"{base}/rounds/{started['id']}") as answer:
                    body: dict[str, object] = await answer.json()
                    progress = body["progress"]
                    assert isinstance(progress, dict)
                    if progress["channel"] is not None:
                        channels_seen.add(int(progress["channel"]))
                    return body

            body: dict[str, object] = {}

            async def finished() -> bool:
                nonlocal body
                body = await done()
                return body["state"] not in ("pending", "running")

            async with asyncio.timeout(scaled(90)):
                for _ in iter(int, 1):  # polling the API as a client does, until the round ends
                    if await finished():
                        break
                    await asyncio.sleep(0.05)
            assert body["state"] == "complete", body
            assert channels_seen == {26, 20}
            async with session.get(f"{base}/measurements?round={started['id']}&limit=10000") as answer:
                samples = (await answer.json())["samples"]
            assert {s["channel"] for s in samples} == {26, 20}
        assert d.sim is not None
        await wait_until(lambda: {mo.channel for mo in d.sim.network.motes} == {26}, 20.0)  # type: ignore[union-attr]
        with Store.open(tmp_path / "state", readonly=True) as store:
            assert store.get_round(started["id"]).wire_id == started["wire_id"]  # type: ignore[union-attr]
    finally:
        await d.stop()
