"""A reflection the data do not fix, on the page: each sensor's second place is drawn as a ghost
(a faded marker with its own ellipse and a line to the estimate it mirrors), the legend and the
tooltips say why and how likely, and the table lists it. The positions are what the real
estimator and writer serve for such a network (canned.mirrored_positions)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.browser.canned import CannedDaemon, mirrored_positions, positions_json
from tests.browser.pages import PageOpener

pytestmark = [pytest.mark.browser, pytest.mark.asyncio(loop_scope="session")]

CENTRES = """sel => Object.fromEntries([...document.querySelectorAll(sel)].map(e => {
  const r = e.querySelector('circle.mk').getBoundingClientRect();
  return [e.dataset.id, [r.x + r.width / 2, r.y + r.height / 2]];
}))"""


async def test_a_second_place_is_drawn_as_a_ghost_and_explained(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    doc, truth = mirrored_positions()
    daemon.positions = doc
    daemon.truth_positions = truth
    p = doc["reflection_p"]
    mirrored = {n["id"]: n for n in doc["nodes"] if "mirror" in n}
    assert sorted(mirrored) == [3, 4, 5, 6]
    page, log = await open_page(url)
    await page.wait_for_selector("#map g.ghost[data-id='6']")
    ghosts: list[dict[str, Any]] = await page.eval_on_selector_all(
        "#map g.ghost",
        "els => els.map(e => ({id: Number(e.dataset.id), x: Number(e.dataset.x), y: Number(e.dataset.y),"
        " title: e.querySelector('title').textContent}))",
    )
    assert sorted(g["id"] for g in ghosts) == [3, 4, 5, 6]
    for g in ghosts:
        m = mirrored[g["id"]]["mirror"]
        assert (g["x"], g["y"]) == pytest.approx((m["x"], m["y"]))
        assert f"the mirror image of the layout fits the readings nearly as well: p = {p:.2f}" in g["title"]
    # Each ghost has its own ellipse and a line to its sensor; the sensors' own ellipses stay.
    ghost_ellipses = await page.eval_on_selector_all(
        "#map ellipse.ghost", "els => els.map(e => Number(e.dataset.id))"
    )
    assert sorted(ghost_ellipses) == [3, 4, 5, 6]
    assert await page.eval_on_selector_all("#map line.ghost-line", "els => els.length") == 4
    own = await page.eval_on_selector_all(
        "#map .ellipses ellipse.ell", "els => els.map(e => Number(e.dataset.id))"
    )
    assert sorted(own) == [2, 3, 4, 5, 6]
    # On the screen, a ghost is its sensor mirrored across the x axis (sensors 1 and 2 are on it).
    sensors = await page.evaluate(CENTRES, "#map g.sensor")
    drawn = await page.evaluate(CENTRES, "#map g.ghost")
    axis_y = sensors["1"][1]
    assert sensors["2"][1] == pytest.approx(axis_y, abs=1.0)
    for key, (gx, gy) in drawn.items():
        sx, sy = sensors[key]
        assert gx == pytest.approx(sx, abs=1.0)
        assert (gy + sy) / 2 == pytest.approx(axis_y, abs=1.0)
    # The sensor's own tooltip names its second place; the legend says why, with p.
    title = await page.text_content("#map g.sensor[data-id='4'] > title") or ""
    m4 = mirrored[4]["mirror"]
    assert f"or at its mirror place ({m4['x']:.2f}, {m4['y']:.2f}) m" in title
    assert await page.is_visible("#legend-mirror")
    legend = await page.inner_text("#legend-mirror")
    assert f"the mirror image of the layout fits the readings nearly as well: p = {p:.2f}" in legend
    # The table: the second place and p, the why in its tooltip; one place for sensors 1 and 2.
    cell = "#table tbody tr[data-id='{}'] > :last-child"  # the last column is the mirror place
    assert (await page.text_content(cell.format(4)) or "") == f"({m4['x']:.2f}, {m4['y']:.2f}), p = {p:.2f}"
    assert "its 95 % region is both ellipses together" in (
        await page.get_attribute(cell.format(4), "title") or ""
    )
    assert (await page.text_content(cell.format(1)) or "") == ""
    assert await page.get_attribute("#table thead th:last-child", "data-key") == "mirror"
    assert "mirror image" in (await page.get_attribute("#table th[data-key='mirror'] button", "title") or "")
    # A later estimate with the reflection fixed: one place each, no ghost, no legend entry.
    await daemon.wait_subscribed()
    daemon.publish("positions", positions_json())
    await page.wait_for_function("document.querySelectorAll('#map g.ghost').length === 0")
    await page.wait_for_selector("#legend-mirror", state="hidden")
    assert await page.get_attribute("#map", "data-ghosts") == "0"
    assert log.errors == []
