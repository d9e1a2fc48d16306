"""Fixtures for the page tests: Debian's headless Chromium driven by Playwright, and the canned daemon."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import AsyncIterator
from typing import Any

import pytest

from tests.browser.canned import CannedDaemon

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


@pytest.fixture
async def browser() -> AsyncIterator[Any]:
    """A headless Chromium (never downloaded: Debian's /usr/bin/chromium), closed after the test."""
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


@pytest.fixture
async def canned(aiohttp_server: Any) -> tuple[CannedDaemon, str]:
    """A canned daemon on 127.0.0.1 (aiohttp_server closes it) and the page's URL."""
    daemon = CannedDaemon()
    server = await aiohttp_server(daemon.app(), host="127.0.0.1")
    return daemon, str(server.make_url("/"))
