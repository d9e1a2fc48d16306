"""The page at 100 sensors: `snapd run` on the simulated `hall`, one round, then the map read as a
person would (links thinned, labels that do not overlap, zoom and pan, one clock, the
calibration's units), and a screenshot of the zoomed map to look at (`SNAPD_SCREENSHOT_DIR=docs`
refreshes docs/page-hall.png; the fitted map's is left in the test's temporary directory)."""

from __future__ import annotations

import json
import os
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from tests.browser import processes
from tests.browser.pages import PageOpener
from tests.timeouts import scaled

pytestmark = [pytest.mark.browser, pytest.mark.slow, pytest.mark.asyncio(loop_scope="session")]

SENSORS = 100
# 100x real time and one poll per link. A whole round of the 100 sensors took 86 s under load 16
# on the 2-core machine: the test stops it once a thousand links are in (after some ten sweeps),
# when every sensor has a position already (the first sweep measures them all).
SERIAL = "sim://hall?time_scale=100"
LINKS_ENOUGH = 1000
ROUND_TIMEOUT_MS = scaled(240_000)

# Every visible label's box on the screen, and whether any two overlap.
LABELS_JS = """() => {
    const boxes = [...document.querySelectorAll('#map g.sensor text.label')].map(t => t.getBoundingClientRect());
    let overlapping = 0;
    for (let i = 0; i < boxes.length; i++) for (let j = i + 1; j < boxes.length; j++) {
        const a = boxes[i], b = boxes[j];
        if (a.left < b.right && b.left < a.right && a.top < b.bottom && b.top < a.bottom) overlapping++;
    }
    return { shown: boxes.length, overlapping };
}"""


# The median of the sensors' places on the screen (page coordinates).
MIDDLE_JS = """() => {
    const boxes = [...document.querySelectorAll('#map g.sensor circle.mk')].map(c => c.getBoundingClientRect());
    const median = (xs) => xs.sort((a, b) => a - b)[Math.floor(xs.length / 2)];
    return [median(boxes.map(b => b.x + b.width / 2)), median(boxes.map(b => b.y + b.height / 2))];
}"""

# The map's zoom factor and pan in pixels (the page keeps them on the SVG for tests).
ZOOM_JS = "() => document.querySelector('#map').dataset.zoom.split(' ').map(Number)"


def _post(url: str, body: dict[str, Any]) -> dict[str, Any]:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}, method="POST"
    )
    with urllib.request.urlopen(request, timeout=scaled(30)) as response:
        answer: dict[str, Any] = json.loads(response.read())
        return answer


@pytest.mark.timeout(420)
async def test_a_hundred_sensors_stay_readable(open_page: PageOpener, tmp_path: Path) -> None:
    port = processes.free_port()
    state = tmp_path / "state"
    state.mkdir()
    child = await processes.start(
        "snapd run",
        ["run", "--serial", SERIAL, "--listen", f"127.0.0.1:{port}", "--state-dir", str(state)],
        tmp_path / "daemon.log",
    )
    url = f"http://127.0.0.1:{port}/"
    try:
        await processes.wait_healthy(child, url)
        page, log = await open_page(url)
        await page.wait_for_selector("#link-state[data-state='up']")
        started = _post(f"{url}api/v1/rounds", {"polls": 1})
        await page.wait_for_function(
            f"document.querySelectorAll('#map g.sensor').length === {SENSORS}"
            f" && Number(document.querySelector('#map').dataset.linksTotal) >= {LINKS_ENOUGH}",
            timeout=ROUND_TIMEOUT_MS,
        )
        # Stopped, so that the sensors hold still for the zoom and the pan.
        _post(f"{url}api/v1/rounds/{started['id']}/stop", {})
        await page.wait_for_function(
            f"/^Round {started['id']}: (stopped|complete)/.test(document.querySelector('#round-state').textContent)",
            timeout=ROUND_TIMEOUT_MS,
        )
        svg = await page.evaluate("({...document.querySelector('#map').dataset})")
        # Thinned by default: each sensor's 3 strongest links, not the thousands it heard.
        assert int(svg["linksDrawn"]) <= 3 * SENSORS
        assert int(svg["linksDrawn"]) >= SENSORS // 2
        assert "links shown (each sensor's 3 strongest)" in await page.inner_text("#legend-links")
        # Labels give way: none overlaps another; some sensors go unlabelled at this size.
        fitted = await page.evaluate(LABELS_JS)
        assert fitted["overlapping"] == 0
        assert 10 <= fitted["shown"] <= SENSORS
        shot = Path(os.environ.get("SNAPD_SCREENSHOT_DIR", str(tmp_path)))
        await page.locator(".map-section").screenshot(path=str(tmp_path / "page-hall-fitted.png"))
        # Zoomed in with the wheel, three notches over the middle of the sensors (their median on the
        # screen): more labels fit, still without overlap, and the scale bar follows.
        # A stopped round's streaming updates already queued may still arrive and move the layout
        # (and with it the fitted scale): the scale bar is compared only across a zoom during
        # which the positions held still, tried again (from the fitted view) when they moved;
        # the queue drains within a few tries.
        for attempt in range(10):
            held = (
                (await processes.get(f"{url}api/v1/positions"))["updated_at"],
                await page.inner_text("#stage"),
            )
            scale_before = await page.text_content("#scale-label")
            middle = await page.evaluate(MIDDLE_JS)
            await page.mouse.move(middle[0], middle[1])
            for _ in range(3):
                await page.mouse.wheel(0, -200)  # each notch zooms by exp(0.4) = 1.49
            await page.wait_for_function(
                "document.querySelector('#zoom-state').textContent.startsWith('zoom 3.3x')"
            )
            zoomed = await page.evaluate(LABELS_JS)
            scale_zoomed = await page.text_content("#scale-label")
            still = held == (
                (await processes.get(f"{url}api/v1/positions"))["updated_at"],
                await page.inner_text("#stage"),
            )
            if still or attempt == 9:
                break  # zoomed in, as the pan below needs (it pans only a zoomed map)
            await page.click("#zoom-fit")
            await page.wait_for_function("document.querySelector('#zoom-state').textContent === ''")
        assert zoomed["overlapping"] == 0
        assert zoomed["shown"] > fitted["shown"]
        assert scale_zoomed != scale_before
        await page.locator(".map-section").screenshot(path=str(shot / "page-hall.png"))
        assert (shot / "page-hall.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        # Dragging pans the map by the drag.
        before = await page.evaluate(ZOOM_JS)
        box = await page.locator("#map").bounding_box()
        assert box is not None
        await page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        await page.mouse.down()
        await page.mouse.move(box["x"] + box["width"] / 2 + 80, box["y"] + box["height"] / 2 + 30, steps=5)
        await page.mouse.up()
        # The pan is drawn on animation frames, step by step of the drag: wait until it has followed
        # the whole drag (a busy browser draws late), rather than read a view from before it.
        await page.wait_for_function(
            "(b) => { const z = document.querySelector('#map').dataset.zoom.split(' ').map(Number);"
            " return Math.abs(z[1] - b[1] - 80) <= 1 && Math.abs(z[2] - b[2] - 30) <= 1; }",
            arg=before,
        )
        after = await page.evaluate(ZOOM_JS)
        assert after[0] == before[0]
        assert after[1] - before[1] == pytest.approx(80, abs=1)
        assert after[2] - before[2] == pytest.approx(30, abs=1)
        await page.click("#zoom-out")
        await page.wait_for_function(
            "document.querySelector('#zoom-state').textContent.startsWith('zoom 2.2x')"
        )
        await page.click("#zoom-fit")
        await page.wait_for_function("document.querySelector('#zoom-state').textContent === ''")
        assert await page.evaluate(ZOOM_JS) == [1, 0, 0]  # the fitted view again
        # One clock: UTC, said so, in the status line and the table alike.
        assert "UTC" in await page.inner_text("#stage")
        assert "UTC" in await page.inner_text("#table tbody tr:first-child")
        # The calibration's spread in its unit (hall reports dBm: dB).
        calibration = await page.inner_text("#calibration")
        assert "sigma" in calibration
        assert "sigma_db" not in calibration
        assert log.errors == []
    finally:
        await child.stop()
