"""The page's geometry module (static/js/geometry.js), run in the browser and checked against numpy."""

from __future__ import annotations

import math
import random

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
