"""A web page from another origin cannot start a round on the daemon; the map page still can.

Real headless Chromium, the real `snapd run` (embedded simulated network, no token: the default),
and a second loopback server for the other site's page. The other page tries what any page may
send cross-site without a CORS preflight: `fetch` in `no-cors` mode (no body; a text/plain JSON
body) and a form POST (text/plain and urlencoded). Each must reach the daemon and be refused.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
import pytest_asyncio
from aiohttp import web

from tests.browser import processes
from tests.browser.pages import PageOpener
from tests.timeouts import scaled

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.asyncio(loop_scope="session")]

WAIT_MS = scaled(60_000)  # a bound, not a speed check

EVIL_PAGE = """<!doctype html>
<html><head><meta charset="utf-8"><title>another site</title></head><body>
<iframe name="sink-a"></iframe><iframe name="sink-b"></iframe>
<form id="plain" method="post" enctype="text/plain" target="sink-a" action="{daemon}api/v1/rounds">
  <input type="hidden" name='{{"polls": 2, "pad": "' value='"}}'>
</form>
<form id="urlencoded" method="post" target="sink-b" action="{daemon}api/v1/rounds/1/stop">
  <input type="hidden" name="polls" value="2">
</form>
<script>
window.done = (async () => {{
  const out = [];
  const tries = [
    {{ method: "POST", mode: "no-cors" }},
    {{ method: "POST", mode: "no-cors", headers: {{ "Content-Type": "text/plain" }}, body: '{{"polls": 2}}' }},
    {{ method: "POST", mode: "no-cors", credentials: "include", body: new URLSearchParams("polls=2") }},
  ];
  for (const init of tries) {{
    try {{ out.push((await fetch("{daemon}api/v1/rounds", init)).type); }}
    catch (err) {{ out.push("error: " + err); }}
  }}
  return out;
}})();
</script></body></html>
"""


@pytest_asyncio.fixture(loop_scope="session")
async def daemon(tmp_path: Path) -> AsyncIterator[tuple[str, processes.Child]]:
    """`snapd run` without a token on a free 127.0.0.1 port (no demo rounds: --serial is given)."""
    port = processes.free_port()
    state = tmp_path / "state"
    state.mkdir()
    args = ["run", "--serial", "sim://paper-exp1?time_scale=20", "--listen", f"127.0.0.1:{port}"]
    child = await processes.start("snapd run", [*args, "--state-dir", str(state)], tmp_path / "daemon.log")
    url = f"http://127.0.0.1:{port}/"
    try:
        await processes.wait_healthy(child, url)
        yield url, child
    finally:
        await child.stop()


async def _serve_other_site(html: str) -> tuple[web.AppRunner, str]:
    async def page(request: web.Request) -> web.Response:
        return web.Response(text=html, content_type="text/html")

    app = web.Application()
    app.router.add_get("/", page)
    runner = web.AppRunner(app)
    await runner.setup()
    site = web.TCPSite(runner, "127.0.0.1", 0)
    await site.start()
    return runner, f"http://127.0.0.1:{runner.addresses[0][1]}/"


def _refused(metrics: str) -> int:
    """How many answers were 403 (snapd_http_responses_total{code="403"})."""
    for line in metrics.splitlines():
        if line.startswith('snapd_http_responses_total{code="403"}'):
            return int(float(line.split()[-1]))
    return 0


async def test_another_sites_page_cannot_start_or_stop_a_round(
    browser: Any, open_page: PageOpener, daemon: tuple[str, processes.Child]
) -> None:
    url, child = daemon
    runner, evil = await _serve_other_site(EVIL_PAGE.format(daemon=url))
    try:
        context = await browser.new_context()
        try:
            page = await context.new_page()
            page.set_default_timeout(WAIT_MS)
            await page.goto(evil)
            fetched = await page.evaluate("window.done")
            assert fetched == ["opaque", "opaque", "opaque"]  # sent; the page may not read the answers
            async with page.expect_response(lambda r: r.url.endswith("/stop")) as stop_answer:
                await page.evaluate("document.querySelector('#urlencoded').submit()")
            assert (await stop_answer.value).status == 403
            async with page.expect_response(lambda r: r.url.endswith("/api/v1/rounds")) as plain_answer:
                await page.evaluate("document.querySelector('#plain').submit()")
            assert (await plain_answer.value).status == 403
        finally:
            await context.close()
        # Every one of the five requests reached the daemon and was refused; no round started.
        assert _refused(await processes.get(f"{url}metrics")) >= 5, child.log_tail()
        assert (await processes.get(f"{url}api/v1/rounds"))["total"] == 0
    finally:
        await runner.cleanup()

    # The map page itself (its own origin, here under the name localhost) still starts a round.
    port = url.rsplit(":", 1)[1].strip("/")
    page, log = await open_page(f"http://localhost:{port}/")
    await page.wait_for_selector("#link-state[data-state='up']", timeout=WAIT_MS)
    await page.fill("#polls", "3")
    await page.click("#start")
    await page.wait_for_function(
        "/^Round 1: (pending|running|complete)/.test(document.querySelector('#round-state').textContent)",
        timeout=WAIT_MS,
    )
    assert (await processes.get(f"{url}api/v1/rounds"))["total"] == 1
    assert log.errors == []
