"""The page's geometry module (static/js/geometry.js), run in the browser and checked against numpy."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import pytest

from tests.browser.canned import CannedDaemon
from tests.browser.pages import PageOpener

# One event loop for the module's tests, so that they share the session's browser.
pytestmark = [pytest.mark.browser, pytest.mark.asyncio(loop_scope="session")]

CHI2_2DOF_95 = 5.991


def random_covariances(count: int) -> list[list[list[float]]]:
    rng = random.Random(6)
    out = []
    for _ in range(count):
        m = np.array([[rng.gauss(0, 1), rng.gauss(0, 1)], [rng.gauss(0, 1), rng.gauss(0, 1)]])
        cov = m @ m.T * rng.uniform(0.01, 4)
        out.append(cov.tolist())
    out.append([[0.0, 0.0], [0.0, 0.0]])  # sensor 1 in the relative frame
    out.append([[0.09, 0.0], [0.0, 0.0]])  # sensor 2: known to be on the x axis
    return out


async def test_ellipse_matches_numpy_eigendecomposition(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    covs = random_covariances(40)
    got = await page.evaluate(
        "async covs => { const g = await import('./static/js/geometry.js'); return covs.map(g.ellipse95); }",
        covs,
    )
    for cov, e in zip(covs, got, strict=True):
        values, vectors = np.linalg.eigh(np.array(cov))
        assert e["major"] == pytest.approx(math.sqrt(CHI2_2DOF_95 * values[1]), rel=1e-9, abs=1e-9)
        assert e["minor"] == pytest.approx(math.sqrt(CHI2_2DOF_95 * max(values[0], 0.0)), rel=1e-6, abs=1e-6)
        if values[1] - values[0] > 1e-9:
            # The major axis is the eigenvector of the largest eigenvalue (up to sign).
            v = vectors[:, 1]
            direction = np.array([math.cos(e["angle"]), math.sin(e["angle"])])
            assert abs(float(direction @ v)) == pytest.approx(1.0, abs=1e-9)


async def test_ellipse_rejects_what_is_not_a_covariance(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    bad = [None, [], [[1, 0]], [[1, 0], [0, "x"]], [[1, 0], [0, None]], [[-1, 0], [0, 1]], [[1, 2], [2, 1]]]
    got = await page.evaluate(
        "async covs => { const g = await import('./static/js/geometry.js'); return covs.map(g.ellipse95); }",
        bad,
    )
    assert got == [None] * len(bad)


async def test_truth_in_the_relative_frame_keeps_distances(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    rng = random.Random(7)
    points = [{"id": i, "x": rng.uniform(-10, 10), "y": rng.uniform(-10, 10)} for i in range(1, 8)]
    got = await page.evaluate(
        "async pts => { const g = await import('./static/js/geometry.js'); return g.toRelativeFrame(pts); }",
        points,
    )
    by_id = {p["id"]: p for p in got}
    assert by_id[1]["x"] == pytest.approx(0, abs=1e-12)
    assert by_id[1]["y"] == pytest.approx(0, abs=1e-12)
    assert by_id[2]["y"] == pytest.approx(0, abs=1e-12)
    assert by_id[2]["x"] > 0
    assert by_id[3]["y"] > 0
    for a in points:
        for b in points:
            d_true = math.dist((a["x"], a["y"]), (b["x"], b["y"]))
            ra, rb = by_id[a["id"]], by_id[b["id"]]
            assert math.dist((ra["x"], ra["y"]), (rb["x"], rb["y"])) == pytest.approx(
                d_true, rel=1e-9, abs=1e-9
            )


SCALE_BARS = [(80, 200, 2, "2 m"), (80, 450, 5, "5 m"), (400, 120, 0.2, "20 cm"), (8, 900, 100, "100 m")]


async def test_scale_bar_is_a_round_length_that_fits(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    for scale, max_px, metres, label in SCALE_BARS:
        got = await page.evaluate(
            "async ([s, m]) => { const g = await import('./static/js/geometry.js'); return g.scaleBar(s, m); }",
            [scale, max_px],
        )
        assert got["metres"] == pytest.approx(metres)
        assert got["label"] == label
        assert got["pixels"] <= max_px


LINKS_JS = """async ([calibration, samples, positions]) => {
    const l = await import('./static/js/links.js');
    const acc = new l.LinkAccumulator(1);
    acc.add(samples);
    return l.linksFor(acc, new Map(positions.map(p => [p.id, p])), calibration);
}"""


async def test_links_average_both_directions_and_sign_residuals_by_strength(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    positions = [{"id": 1, "x": 0.0, "y": 0.0}, {"id": 2, "x": 10.0, "y": 0.0}]
    # dBm: predicted at 10 m is -23 * 1 - 37.7 = -60.7; readings 3 dB above it are stronger.
    dbm = {"unit": "dbm", "a": -23.0, "b": 1.0, "c": -37.7, "sigma_db": 3.9}
    samples = [
        {"tx": 1, "rx": 2, "rssi": -57.7, "kind": "dbm"},
        {"tx": 2, "rx": 1, "rssi": -56.7, "kind": "dbm"},
        {"tx": 2, "rx": 1, "rssi": -58.7, "kind": "dbm"},
        {"tx": 2, "rx": 2, "rssi": 0.0, "kind": "dbm"},  # a sensor never links to itself
        {"tx": 1, "rx": 2, "rssi": None, "kind": "dbm"},  # a sample without a reading is skipped
    ]
    (link,) = await page.evaluate(LINKS_JS, [dbm, samples, positions])
    assert (link["a"], link["b"], link["n"]) == (1, 2, 3)
    assert link["rssi"] == pytest.approx(-57.7)
    assert link["residual"] == pytest.approx(3.0)
    assert link["stronger"] == pytest.approx(3.0)
    # ADC (CC1000): the reading grows as the signal fades, so a reading above the model is weaker.
    adc = {"unit": "adc", "a": 173.0, "b": 1.0, "c": 45.0, "sigma_db": 20.0}
    samples = [{"tx": 1, "rx": 2, "rssi": 228.0, "kind": "adc"}]
    (link,) = await page.evaluate(LINKS_JS, [adc, samples, positions])
    assert link["residual"] == pytest.approx(10.0)
    assert link["stronger"] == pytest.approx(-10.0)
    # Samples in another unit than the calibration's: the RSSI is shown, the residual is not.
    (link,) = await page.evaluate(
        LINKS_JS, [adc, [{"tx": 1, "rx": 2, "rssi": -60.0, "kind": "dbm"}], positions]
    )
    assert link["rssi"] == pytest.approx(-60.0)
    assert link["residual"] is None


DENSE_JS = """async (n) => {
    const { drawMap } = await import('./static/js/map.js');
    const sensors = [];
    for (let i = 1; i <= n; i++) {
        sensors.push({ id: i, x: i % 6, y: Math.floor(i / 6), ellipse: null, status: 'ok', flags: [], anchor: false, active: false });
    }
    const links = [];
    for (let a = 1; a <= n; a++) for (let b = a + 1; b <= n; b++) links.push({ a, b, rssi: -40 - a - b, residual: null, n: 1 });
    const svg = document.getElementById('map');
    drawMap(svg, { sensors, anchors: [], truth: null, links, frame: 'relative', unit: 'dBm', sigma: 4, sign: 1 },
            { links: 'rssi', ellipses: true, truth: false });
    const segments = [...svg.querySelectorAll('path.link-bucket')].map(p => p.getAttribute('d').split('M').length - 1);
    return { lines: svg.querySelectorAll('line.link').length, buckets: segments.length, segments: segments.reduce((s, x) => s + x, 0) };
}"""


async def test_a_dense_network_draws_its_links_as_few_paths(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    # 20 sensors, 190 links: one element each (with a tooltip).
    few = await page.evaluate(DENSE_JS, 20)
    assert few == {"lines": 190, "buckets": 0, "segments": 0}
    # 30 sensors, 435 links: every link still drawn, in at most 8 styles, one path per style.
    many = await page.evaluate(DENSE_JS, 30)
    assert many["lines"] == 0
    assert 1 < many["buckets"] <= 8
    assert many["segments"] == 435


async def test_each_sensors_best_links_are_kept(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    # Sensor 1 hears 2..6, with 2 strongest; the other pairs are weak.
    links = [{"a": 1, "b": b, "rssi": -40.0 - 5 * b} for b in range(2, 7)]
    links += [{"a": 5, "b": 6, "rssi": -90.0}, {"a": 2, "b": 3, "rssi": float("nan")}]
    kept = await page.evaluate(
        """async ([links, k]) => {
            const m = await import('./static/js/links.js');
            return m.bestPerSensor(links, k, (l) => l.rssi).map((l) => `${l.a}-${l.b}`);
        }""",
        [links, 2],
    )
    # 1's best two (1-2, 1-3); every other sensor's own best: 4 and 5 and 6 keep theirs with 1,
    # and 5-6 is 5's (and 6's) second best. The link with no finite score is never drawn.
    assert kept == ["1-2", "1-3", "1-4", "1-5", "1-6", "5-6"]
    everything = await page.evaluate(
        """async (links) => (await import('./static/js/links.js')).bestPerSensor(links, 0, (l) => l.rssi).length""",
        links,
    )
    assert everything == 6


async def test_labels_never_overlap_each_other_or_a_marker(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    rng = random.Random(3)
    items: list[dict[str, Any]] = [
        {"id": k, "x": rng.uniform(0, 300), "y": rng.uniform(0, 200), "text": str(k)} for k in range(1, 121)
    ]
    placed = await page.evaluate(
        """async (items) => {
            const g = await import('./static/js/geometry.js');
            return [...g.placeLabels(items, { charPx: 8, heightPx: 15 }).entries()];
        }""",
        items,
    )
    by_id = {k: item for k, item in ((i["id"], i) for i in items)}
    boxes = []
    for node_id, at in placed:
        item = by_id[node_id]
        width = 8 * len(item["text"])
        left = item["x"] + at["x"] - (width if at["anchor"] == "end" else 0)
        top = item["y"] + at["y"] - 0.78 * 15
        boxes.append((node_id, left, top, width, 15.0))
    assert 20 < len(boxes) < len(items)  # crowded: some give way, many fit
    for k, (i, x1, y1, w1, h1) in enumerate(boxes):
        for j, x2, y2, w2, h2 in boxes[k + 1 :]:
            assert not (
                x1 < x2 + w2 - 1e-6 and x2 < x1 + w1 - 1e-6 and y1 < y2 + h2 - 1e-6 and y2 < y1 + h1 - 1e-6
            ), (i, j)
        for other in items:
            if other["id"] == i:
                continue
            ox, oy = other["x"] - 7, other["y"] - 7
            assert not (x1 < ox + 14 and ox < x1 + w1 and y1 < oy + 14 and oy < y1 + h1), (i, other["id"])


async def test_zoom_about_a_point_keeps_it_in_place(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, _ = await open_page(url)
    got = await page.evaluate(
        """async () => {
            const g = await import('./static/js/geometry.js');
            const base = { scale: 10, x: (m) => 100 + 10 * m, y: (m) => 200 - 10 * m };
            const z1 = g.zoomAbout({ k: 1, tx: 0, ty: 0 }, 2, 150, 120);
            const v = g.zoomView(base, z1);
            // The world point under (150, 120) before the zoom: x = 5, y = 8.
            const back = g.zoomAbout(z1, 0.25, 10, 10);
            return { z1, at: [v.x(5), v.y(8)], scale: v.scale, back };
        }"""
    )
    assert got["z1"]["k"] == 2
    assert got["at"] == [pytest.approx(150), pytest.approx(120)]
    assert got["scale"] == 20
    assert got["back"] == {"k": 1, "tx": 0, "ty": 0}  # never below the fitted view
