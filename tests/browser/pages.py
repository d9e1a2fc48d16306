"""Opening the page in a browser and recording what it said on its console."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit

from tests.timeouts import scaled


@dataclass
class PageLog:
    """What the page said on its console: errors (console.error and uncaught exceptions)."""

    errors: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)  # every URL the page asked for

    def record_console(self, message: Any) -> None:
        if message.type == "error":
            self.errors.append(f"console.error: {message.text}")

    def record_request(self, request: Any) -> None:
        self.requests.append(request.url)

    def record_exception(self, error: Any) -> None:
        self.errors.append(f"uncaught: {error}")


class PageOpener:
    """Opens pages in fresh browser contexts and closes them all at the end of the test."""

    def __init__(self, browser: Any) -> None:
        self.browser = browser
        self.contexts: list[Any] = []

    async def __call__(self, url: str, *, width: int = 1280, height: int = 900) -> tuple[Any, PageLog]:
        """Opens `url` (clipboard allowed) and waits for the page's first full draw."""
        context = await self.browser.new_context(viewport={"width": width, "height": height})
        self.contexts.append(context)
        parts = urlsplit(url)
        await context.grant_permissions(
            ["clipboard-read", "clipboard-write"], origin=f"{parts.scheme}://{parts.netloc}"
        )
        page = await context.new_page()
        log = PageLog()
        page.on("console", log.record_console)
        page.on("pageerror", log.record_exception)
        page.on("request", log.record_request)
        page.set_default_timeout(scaled(30_000))  # a bound, not a speed check: the machine may be loaded
        await page.goto(url)
        await page.wait_for_selector("body[data-ready='true']")
        return page, log

    async def close(self) -> None:
        for context in self.contexts:
            await context.close()
        self.contexts.clear()
