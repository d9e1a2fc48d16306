"""Refreshes docs/page.png: `python -m tests.browser.screenshot [URL | --canned] [-o FILE]`.

By default it starts `snapd run` on the simulated paper-exp1 network (20x time, a temporary state
directory, a free 127.0.0.1 port), runs one round of 10 polls and shoots the page once the round is
complete. With a URL it shoots that running daemon's page as it is; with --canned, the canned
daemon of the page tests.
"""

from __future__ import annotations

import argparse
import asyncio
import tempfile
from pathlib import Path

import aiohttp
from aiohttp import web

from tests.browser import processes
from tests.browser.canned import CannedDaemon
from tests.browser.conftest import CHROMIUM, CHROMIUM_ARGS
from tests.timeouts import scaled

ROUND_TIMEOUT_S = 60.0


async def shoot(url: str, out: Path, *, truth: bool, links: str = "rssi") -> None:
    from playwright.async_api import async_playwright

    async with async_playwright() as pw:
        browser = await pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = await browser.new_page(viewport={"width": 1280, "height": 1000})
            await page.goto(url)
            await page.wait_for_selector("#map g.sensor", timeout=scaled(60_000))
            await page.check(f"input[name='links'][value='{links}']")
            if truth and await page.is_visible("#truth-toggle"):
                await page.check("#show-truth")
            await page.wait_for_timeout(500)  # let the links' first read land
            await page.screenshot(path=str(out), full_page=True)
        finally:
            await browser.close()


async def run_one_round(url: str) -> None:
    """POSTs a round of 10 polls and waits (bounded) until it is complete."""
    loop = asyncio.get_running_loop()
    async with aiohttp.ClientSession() as session:
        async with session.post(f"{url}api/v1/rounds", json={"polls": 10}) as response:
            if response.status != 202:
                raise SystemExit(f"the daemon refused the round: {response.status} {await response.text()}")
            round_id = (await response.json())["id"]
        deadline = loop.time() + ROUND_TIMEOUT_S
        while loop.time() < deadline:
            async with session.get(f"{url}api/v1/rounds/{round_id}") as response:
                state = (await response.json())["state"]
            if state == "complete":
                return
            if state in ("stopped", "failed"):
                raise SystemExit(f"round {round_id} ended {state}")
            await asyncio.sleep(0.5)
    raise SystemExit(f"round {round_id} did not complete within {ROUND_TIMEOUT_S} s")


async def shoot_real_daemon(out: Path, *, truth: bool, links: str) -> None:
    with tempfile.TemporaryDirectory(prefix="snapd-shot-") as tmp:
        port = processes.free_port()
        url = f"http://127.0.0.1:{port}/"
        child = await processes.start(
            "snapd run",
            [
                "run",
                "--serial",
                "sim://paper-exp1?time_scale=20",
                "--listen",
                f"127.0.0.1:{port}",
                "--state-dir",
                tmp,
            ],
            Path(tmp) / "daemon.log",
        )
        try:
            await processes.wait_healthy(child, url)
            await run_one_round(url)
            await shoot(url, out, truth=truth, links=links)
        finally:
            await child.stop()


async def shoot_canned(out: Path, *, truth: bool, links: str) -> None:
    runner = web.AppRunner(CannedDaemon().app())
    await runner.setup()
    try:
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        await shoot(f"http://127.0.0.1:{runner.addresses[0][1]}/", out, truth=truth, links=links)
    finally:
        await runner.cleanup()


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("url", nargs="?", help="a running daemon's page")
    parser.add_argument("--canned", action="store_true", help="shoot the canned daemon of the tests")
    parser.add_argument("-o", "--output", type=Path, default=Path("docs/page.png"))
    parser.add_argument("--no-truth", action="store_true", help="leave the true-position overlay off")
    parser.add_argument(
        "--links", choices=["none", "rssi", "residual"], default="rssi", help="how links are drawn"
    )
    args = parser.parse_args()
    truth = not args.no_truth
    if args.url:
        await shoot(args.url, args.output, truth=truth, links=args.links)
    elif args.canned:
        await shoot_canned(args.output, truth=truth, links=args.links)
    else:
        await shoot_real_daemon(args.output, truth=truth, links=args.links)


if __name__ == "__main__":
    asyncio.run(main())
