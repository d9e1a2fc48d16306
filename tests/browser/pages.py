"""Opening the page in a browser and recording what it said on its console."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any
from urllib.parse import urlsplit


@dataclass
class PageLog:
    """What the page said on its console: errors (console.error and uncaught exceptions)."""

    errors: list[str] = field(default_factory=list)

    def record_console(self, message: Any) -> None:
        if message.type == "error":
            self.errors.append(f"console.error: {message.text}")

    def record_exception(self, error: Any) -> None:
        self.errors.append(f"uncaught: {error}")


async def open_page(browser: Any, url: str, *, width: int = 1280, height: int = 900) -> tuple[Any, PageLog]:
    """Opens `url` in a fresh context (clipboard allowed) and waits for the page's first full draw."""
    context = await browser.new_context(viewport={"width": width, "height": height})
    parts = urlsplit(url)
    await context.grant_permissions(
        ["clipboard-read", "clipboard-write"], origin=f"{parts.scheme}://{parts.netloc}"
    )
    page = await context.new_page()
    log = PageLog()
    page.on("console", log.record_console)
    page.on("pageerror", log.record_exception)
    page.set_default_timeout(15_000)
    await page.goto(url)
    await page.wait_for_selector("body[data-ready='true']")
    return page, log
