"""Fixtures for the page tests: Debian's headless Chromium driven by Playwright, and the canned daemon."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import AsyncIterator
from typing import Any

import pytest
import pytest_asyncio
from aiohttp import web

from tests.browser.canned import CannedDaemon
from tests.browser.pages import PageOpener

CHROMIUM = os.environ.get("SNAPD_CHROMIUM", "/usr/bin/chromium")
# Flags for a quiet, offline, sandbox-less headless run (the tests run as root in CI containers).
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def browser_missing() -> str | None:
    """Why the browser tests cannot run here, or None when they can."""
    if importlib.util.find_spec("playwright") is None:
        return "playwright is not installed (pip install -e '.[browser]')"
    if not os.access(CHROMIUM, os.X_OK):
        return f"{CHROMIUM} is missing (Debian's chromium package: run scripts/install-browser as root)"
    return None


@pytest_asyncio.fixture(scope="session", loop_scope="session")
async def browser() -> AsyncIterator[Any]:
    """One headless Chromium for the session (never downloaded: Debian's /usr/bin/chromium).

    Shared because launching it costs about a second on a loaded machine; every test still gets
    a fresh browser context (open_page), so no cookies, storage or permissions leak between tests.
    """
    reason = browser_missing()
    if reason is not None:
        pytest.skip(reason)
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        instance = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield instance
        finally:
            await instance.close()


@pytest_asyncio.fixture(loop_scope="session")
async def open_page(browser: Any) -> AsyncIterator[PageOpener]:
    """`await open_page(url)` -> (page, its console log), in a fresh context closed after the test."""
    opener = PageOpener(browser)
    try:
        yield opener
    finally:
        await opener.close()


@pytest_asyncio.fixture(loop_scope="session")
async def canned() -> AsyncIterator[tuple[CannedDaemon, str]]:
    """A fresh canned daemon on a free 127.0.0.1 port, and the page's URL."""
    daemon = CannedDaemon()
    runner = web.AppRunner(daemon.app())
    await runner.setup()
    try:
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        yield daemon, f"http://127.0.0.1:{runner.addresses[0][1]}/"
    finally:
        await runner.cleanup()
