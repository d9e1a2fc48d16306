"""The page in headless Chromium against the real daemon (`snapd run`) and the simulator.

The embedded simulated network runs 20x faster than real time; the link-down test runs the
simulator as its own `snapd sim --pty` process and kills it by pid.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio

from tests.browser import processes
from tests.browser.pages import PageOpener
from tests.timeouts import scaled

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.asyncio(loop_scope="session")]

SCENARIO = "paper-exp1"
SENSORS = [1, 2, 3, 4, 5]  # the scenario's motes (sensor 1 is also the relay)
TIME_SCALE = 8
# Per sensor: a round of some 15 s at 8x, so each sweep lasts seconds and the page draws it under load.
POLLS = 60
TOKEN = "page-test-token"
ROUND_TIMEOUT_MS = scaled(60_000)  # bounded waits in the browser; the rounds take a few seconds


@dataclass
class Daemon:
    url: str
    child: processes.Child


async def run_daemon(tmp_path: Path, serial: str, *, token: str | None = None) -> Daemon:
    port = processes.free_port()
    state = tmp_path / "state"
    state.mkdir()
    child = await processes.start(
        "snapd run",
        ["run", "--serial", serial, "--listen", f"127.0.0.1:{port}", "--state-dir", str(state)],
        tmp_path / "daemon.log",
        env={"SNAPD_HTTP__API_TOKEN": token} if token else None,
    )
    url = f"http://127.0.0.1:{port}/"
    try:
        await processes.wait_healthy(child, url)
    except BaseException:
        await child.stop()
        raise
    return Daemon(url, child)


@pytest_asyncio.fixture(loop_scope="session")
async def daemon(tmp_path: Path) -> AsyncIterator[Daemon]:
    """`snapd run` on the embedded simulated network, on a free 127.0.0.1 port and a fresh state
    dir, with an API token (so the page's 401 path runs against the real middleware)."""
    d = await run_daemon(tmp_path, f"sim://{SCENARIO}?time_scale={TIME_SCALE}", token=TOKEN)
    try:
        yield d
    finally:
        await d.child.stop()


# Records, at every change of the page while round 1 is running, whether any sensor's estimate
# moved (its metres, not the view refitting). An observer rather than polling from the test: it
# sees every state, however short. (Which sensor is active is checked on the continuous round 2,
# which runs until stopped: on a starved machine the page may draw round 1 only a few times, none
# of them inside a sensor's turn.)
WATCH_ROUND_JS = """() => {
    window.roundSeen = { running: false, moved: false };
    const first = {};
    new MutationObserver(() => {
        if (!/^Round 1: running/.test(document.querySelector('#round-state').textContent)) return;
        window.roundSeen.running = true;
        for (const e of document.querySelectorAll('#map g.sensor')) {
            const where = e.dataset.x + ',' + e.dataset.y;
            if (!(e.dataset.id in first)) first[e.dataset.id] = where;
            else if (first[e.dataset.id] !== where) window.roundSeen.moved = true;
        }
    }).observe(document.body, { subtree: true, childList: true, characterData: true });
}"""


async def round_state(page: Any) -> str:
    text: str = await page.inner_text("#round-state")
    return text


async def test_page_follows_a_round_on_the_real_daemon(open_page: PageOpener, daemon: Daemon) -> None:
    page, log = await open_page(daemon.url)
    await page.wait_for_selector("#link-state[data-state='up']", timeout=ROUND_TIMEOUT_MS)
    assert log.errors == []  # loaded and drawn with no console error
    await page.evaluate(WATCH_ROUND_JS)
    await page.fill("#polls", str(POLLS))
    await page.click("#start")
    # The daemon wants its token: the page asks, then retries the start with it.
    await page.wait_for_selector("#token-box:not([hidden])")
    await page.fill("#token", TOKEN)
    await page.press("#token", "Enter")
    await page.wait_for_function(
        "document.querySelector('#round-state').textContent.startsWith('Round 1: complete')",
        timeout=ROUND_TIMEOUT_MS,
    )
    # While it ran, the sensors moved, with no reload.
    assert await page.evaluate("window.roundSeen") == {"running": True, "moved": True}
    # Every sensor is on the map with its id, in the frame the daemon names, with its links.
    ids = await page.eval_on_selector_all("#map g.sensor", "els => els.map(e => Number(e.dataset.id)).sort()")
    assert ids == SENSORS
    assert "relative" in await page.inner_text("#frame-name")
    assert "final" in await page.inner_text("#stage")
    await page.wait_for_selector("#map line.link", state="attached", timeout=ROUND_TIMEOUT_MS)
    # The simulator's truth can be overlaid.
    await page.check("#show-truth")
    await page.wait_for_selector("#map .truth-mark", state="attached")
    assert await page.locator("#map .truth-mark").count() == len(SENSORS)
    # A continuous round, stopped from the page.
    await page.check("#continuous")
    await page.click("#start")
    await page.wait_for_function(
        "/^Round 2: (pending|running)/.test(document.querySelector('#round-state').textContent)"
    )
    # While it runs, the sensor whose turn it is is highlighted, with its ring, on the map and in
    # the table (the continuous round goes on until stopped, so this holds however slow the page).
    active = page.locator("#map g.sensor.active")
    await active.first.wait_for(state="attached", timeout=ROUND_TIMEOUT_MS)
    await page.wait_for_selector("#map g.sensor.active circle.active-ring", state="attached")
    await page.wait_for_selector("#table tr.row-active", state="attached")
    await page.click("#stop")
    await page.wait_for_function(
        "document.querySelector('#round-state').textContent.startsWith('Round 2: stopped')",
        timeout=ROUND_TIMEOUT_MS,
    )
    await page.wait_for_function("!document.querySelector('#start').disabled")
    assert (await round_state(page)).startswith("Round 2: stopped")
    # The only console lines: the browser's own note of the one expected 401.
    assert len(log.errors) == 1
    assert "401" in log.errors[0]


async def test_page_shows_the_link_down_when_the_simulator_dies(
    open_page: PageOpener, tmp_path: Path
) -> None:
    sim = await processes.start(
        "snapd sim",
        ["sim", SCENARIO, "--pty", "--time-scale", str(TIME_SCALE)],
        tmp_path / "sim.log",
        stdout_pipe=True,
    )
    try:
        device = await processes.read_device_path(sim)
        daemon = await run_daemon(tmp_path, device)
        try:
            page, log = await open_page(f"{daemon.url}?health_ms=300")
            await page.wait_for_selector("#link-state[data-state='up']", timeout=ROUND_TIMEOUT_MS)
            assert await page.is_hidden("#banner")
            await sim.kill()
            await page.wait_for_selector("#banner[data-kind='link']", timeout=ROUND_TIMEOUT_MS)
            assert "link to the relay is down" in await page.inner_text("#banner")
            assert await page.get_attribute("#link-state", "data-state") == "down"
            assert log.errors == []
        finally:
            await daemon.child.stop()
        # The daemon itself gone: the page says it is unreachable.
        await page.wait_for_selector("#banner[data-kind='daemon']", timeout=ROUND_TIMEOUT_MS)
    finally:
        await sim.stop()
