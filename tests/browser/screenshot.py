"""Refreshes docs/page.png: `python -m tests.browser.screenshot [URL] [-o FILE]`.

With a URL (a running `snapd run`), it shoots that page once its positions are drawn; without one,
it serves the canned daemon of the page tests on a free 127.0.0.1 port.
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from aiohttp import web

from tests.browser.canned import CannedDaemon
from tests.browser.conftest import CHROMIUM, CHROMIUM_ARGS


async def shoot(url: str, out: Path, *, truth: bool, links: str = "rssi") -> None:
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = await browser.new_page(viewport={"width": 1280, "height": 1000})
            await page.goto(url)
            await page.wait_for_selector("#map g.sensor", timeout=60_000)
            await page.check(f"input[name='links'][value='{links}']")
            if truth and await page.is_visible("#truth-toggle"):
                await page.check("#show-truth")
            await page.wait_for_timeout(500)  # let the links' first read land
            await page.screenshot(path=str(out), full_page=True)
        finally:
            await browser.close()


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("url", nargs="?", help="a running daemon's page (default: the canned daemon)")
    parser.add_argument("-o", "--output", type=Path, default=Path("docs/page.png"))
    parser.add_argument("--no-truth", action="store_true", help="leave the true-position overlay off")
    parser.add_argument(
        "--links", choices=["none", "rssi", "residual"], default="rssi", help="how links are drawn"
    )
    args = parser.parse_args()
    if args.url:
        await shoot(args.url, args.output, truth=not args.no_truth, links=args.links)
        return
    runner = web.AppRunner(CannedDaemon().app())
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    try:
        port = runner.addresses[0][1]
        await shoot(f"http://127.0.0.1:{port}/", args.output, truth=not args.no_truth, links=args.links)
    finally:
        await runner.cleanup()


if __name__ == "__main__":
    asyncio.run(main())
