"""The page's event stream against snapd's own HTTP app (on an in-memory service): a stream that
drops resumes where it was, without a reload; after a daemon restart the `reset` event makes
the page read everything again."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import Any

import pytest
import pytest_asyncio
from aiohttp import web

from snapd.config import load_settings
from snapd.daemon.events import EventHub
from snapd.domain import Event, NodeInfo
from snapd.http import make_app
from tests.browser.pages import PageOpener
from tests.http_api.fake_service import T0, FakeService

pytestmark = [pytest.mark.browser, pytest.mark.asyncio(loop_scope="session")]

# Sensor 2's battery cell in the table (the last column); FakeService.nodes() says 3000 mV.
BATTERY_OF_2 = """() => {
    for (const row of document.querySelectorAll('#table tbody tr')) {
        const battery = document.querySelector("#table th[data-key='battery']").cellIndex;
        if (row.cells[0].textContent.trim() === '2') return row.cells[battery].textContent.trim();
    }
    return null;
}"""


def _battery(millivolts: int) -> Event:
    return Event("node", NodeInfo(id=2, last_seen=T0, battery_mv=millivolts, state="idle"))


def _lagging_hub() -> EventHub:
    # A queue of one: two events published at once end the stream after the first, as a
    # client too slow to keep up (or a network blip) would; the browser then reconnects.
    return EventHub(queue_size=1)


@pytest_asyncio.fixture(loop_scope="session")
async def served() -> AsyncIterator[tuple[FakeService, str]]:
    service = FakeService()
    service.hub = _lagging_hub()
    runner = web.AppRunner(make_app(service, load_settings(None, env={})))
    await runner.setup()
    try:
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        yield service, f"http://127.0.0.1:{runner.addresses[0][1]}/"
    finally:
        await runner.cleanup()


async def _wait_subscribed(service: FakeService) -> None:
    for _ in range(400):  # bounded: 10 s
        if service.hub.subscribers:
            return
        await asyncio.sleep(0.025)
    raise AssertionError("the page's event stream never subscribed")


async def _battery_shown(page: Any, millivolts: int) -> None:
    await page.wait_for_function(f"() => ({BATTERY_OF_2})() === '{millivolts}'")


async def test_a_dropped_stream_resumes_with_what_it_missed(
    open_page: PageOpener, served: tuple[FakeService, str]
) -> None:
    service, url = served
    page, log = await open_page(url)
    await _wait_subscribed(service)
    service.hub.publish(_battery(2101))
    await _battery_shown(page, 2101)
    loads = sum("api/v1/nodes" in r for r in log.requests)
    # Two at once: the stream ends after the first; the browser reconnects with its
    # Last-Event-ID and gets the second replayed. A reload would show 3000 instead.
    service.hub.publish(_battery(2202))
    service.hub.publish(_battery(2303))
    await _battery_shown(page, 2303)
    assert service.hub.lagged == 1
    assert service.hub.resumed == 1
    assert sum("api/v1/nodes" in r for r in log.requests) == loads  # resumed: nothing re-read
    assert log.errors == []


async def test_after_a_restart_the_reset_event_makes_the_page_reload(
    open_page: PageOpener, served: tuple[FakeService, str]
) -> None:
    service, url = served
    page, log = await open_page(url)
    await _wait_subscribed(service)
    old = service.hub
    old.publish(_battery(2101))
    await _battery_shown(page, 2101)
    # The daemon "restarts": a new hub (a new boot token) takes the next streams, and the old
    # stream ends. The browser reconnects with an id of the old process and gets `reset`.
    service.hub = _lagging_hub()
    old.publish(_battery(2202))
    old.publish(_battery(2303))
    await _battery_shown(page, 3000)  # re-read from GET /api/v1/nodes
    assert service.hub.resets == 1
    assert log.errors == []
