"""How long the map page takes to redraw its SVG map, in headless Chromium.

`python -m benchmarks.page_draw [--sensors 5 44 200] [--repeat 200]`: serves the packaged page
files on a free 127.0.0.1 port, opens the page in Debian's Chromium (/usr/bin/chromium), and times
the module's own `drawMap()` on a seeded synthetic network of N sensors with every pair linked
(N(N-1)/2 links), ellipses and truth shown. Prints the median and 95th percentile per N.
"""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path

from aiohttp import web

import snapd

STATIC = Path(snapd.__file__).parent / "http" / "static"
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]

# Runs in the page: a seeded network of n sensors, then `repeat` timed redraws.
TIMING_JS = """async ([n, repeat]) => {
  const { drawMap } = await import('./static/js/map.js');
  const { ellipse95 } = await import('./static/js/geometry.js');
  let seed = 6;
  const rand = () => { seed = (seed * 1103515245 + 12345) % 2147483648; return seed / 2147483648; };
  const side = Math.sqrt(n) * 3;
  const sensors = [];
  for (let i = 1; i <= n; i++) {
    const v = 0.05 + rand();
    sensors.push({ id: i, x: rand() * side, y: rand() * side, ellipse: ellipse95([[v, 0.1 * v], [0.1 * v, v / 2]]),
                   status: i % 7 === 0 ? 'unloc' : 'ok', flags: [], anchor: false, active: i === 2 });
  }
  const links = [];
  for (let a = 1; a <= n; a++) for (let b = a + 1; b <= n; b++)
    links.push({ a, b, rssi: -40 - 40 * rand(), residual: 6 * (rand() - 0.5), stronger: 6 * (rand() - 0.5), n: 20 });
  const truth = sensors.map(s => ({ id: s.id, x: s.x + 0.3, y: s.y - 0.2 }));
  const model = { sensors, anchors: [], truth, links, frame: 'relative', unit: 'dBm', sigma: 4, sign: 1 };
  const options = { links: 'rssi', ellipses: true, truth: true };
  const svg = document.getElementById('map');
  for (let i = 0; i < 10; i++) drawMap(svg, model, options);  // warm up
  const times = [];
  for (let i = 0; i < repeat; i++) {
    const t0 = performance.now();
    drawMap(svg, model, options);
    svg.getBBox();  // include the browser's layout of what was drawn
    times.push(performance.now() - t0);
  }
  times.sort((x, y) => x - y);
  return { median: times[Math.floor(repeat / 2)], p95: times[Math.floor(repeat * 0.95)], links: links.length };
}"""


async def measure(sensor_counts: list[int], repeat: int) -> None:
    from playwright.async_api import async_playwright

    app = web.Application()

    async def index(request: web.Request) -> web.StreamResponse:
        del request
        return web.FileResponse(STATIC / "index.html")

    app.router.add_get("/", index)
    app.router.add_static("/static/", STATIC)
    runner = web.AppRunner(app)
    await runner.setup()
    try:
        site = web.TCPSite(runner, "127.0.0.1", 0)
        await site.start()
        url = f"http://127.0.0.1:{runner.addresses[0][1]}/"
        async with async_playwright() as pw:
            browser = await pw.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            try:
                page = await browser.new_page(viewport={"width": 1280, "height": 900})
                # The page's own fetches fail here (no API): only drawMap is timed.
                await page.route("**/api/v1/**", lambda route: route.abort())
                await page.goto(url)
                print(f"drawMap in headless Chromium, {repeat} redraws each (ms)")
                print(f"{'sensors':>8} {'links':>7} {'median':>8} {'p95':>8}")
                for n in sensor_counts:
                    r = await page.evaluate(TIMING_JS, [n, repeat])
                    print(f"{n:>8} {r['links']:>7} {r['median']:>8.2f} {r['p95']:>8.2f}")
            finally:
                await browser.close()
    finally:
        await runner.cleanup()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sensors", type=int, nargs="+", default=[5, 44, 200])
    parser.add_argument("--repeat", type=int, default=200)
    args = parser.parse_args()
    asyncio.run(measure(args.sensors, args.repeat))


if __name__ == "__main__":
    main()
