"""The page in headless Chromium against the canned daemon: every state it must show."""

from __future__ import annotations

import re
from typing import Any

import pytest

from tests.browser.canned import TRUTH, CannedDaemon, positions_json
from tests.browser.pages import PageOpener
from tests.timeouts import scaled

# One event loop for the module's tests, so that they share the session's browser.
pytestmark = [pytest.mark.browser, pytest.mark.asyncio(loop_scope="session")]


async def sensor_ids(page: Any) -> list[int]:
    ids = await page.eval_on_selector_all("#map g.sensor", "els => els.map(e => Number(e.dataset.id))")
    return sorted(ids)


async def test_page_shows_every_sensor_its_status_and_the_frame(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    _, url = canned
    page, log = await open_page(url)
    await page.wait_for_selector("#map g.sensor[data-id='5']")
    assert await sensor_ids(page) == [1, 2, 3, 4, 5]
    # Each flag is drawn apart: not localizable, outlier; a localized sensor is plain.
    assert await page.get_attribute("#map g.sensor[data-id='4']", "class") == "sensor unloc"
    assert await page.get_attribute("#map g.sensor[data-id='5']", "class") == "sensor outlier"
    assert await page.get_attribute("#map g.sensor[data-id='3']", "class") == "sensor ok"
    # Sensor 1 defines the relative frame (zero covariance): no ellipse; the others have one.
    ellipse_ids = await page.eval_on_selector_all(
        "#map ellipse.ell", "els => els.map(e => Number(e.dataset.id))"
    )
    assert sorted(ellipse_ids) == [2, 3, 4, 5]
    assert "relative" in await page.inner_text("#frame-name")
    assert re.fullmatch(r"\d+ (m|cm)", await page.text_content("#scale-label") or "")
    # The silent sensor 6 has no position: listed beside the map and in the table.
    assert "sensor 6: silent" in await page.inner_text("#off-map")
    rows = await page.eval_on_selector_all("#table tbody tr", "els => els.map(e => Number(e.dataset.id))")
    assert rows == [1, 2, 3, 4, 5, 6]
    calibration = await page.inner_text("#calibration")
    assert "-37.7" in calibration
    assert "c -41" in calibration
    assert "null" not in calibration
    assert "relative frame" in await page.inner_text("#anchors")
    assert await page.get_attribute("#link-state", "data-state") == "up"
    assert await page.is_hidden("#banner")
    # Offline by construction: every request goes to the daemon itself (or is inline data).
    assert log.requests
    assert [u for u in log.requests if not (u.startswith(url) or u.startswith("data:"))] == []
    assert log.errors == []


async def test_links_by_rssi_and_by_residual(open_page: PageOpener, canned: tuple[CannedDaemon, str]) -> None:
    _, url = canned
    page, log = await open_page(url)
    await page.wait_for_selector("#map line.link", state="attached")
    links = await page.eval_on_selector_all("#map line.link", "els => els.map(e => e.dataset.link)")
    assert sorted(links) == sorted(f"{a}-{b}" for a in range(1, 6) for b in range(a + 1, 6))
    rssi_titles = await page.eval_on_selector_all(
        "#map line.link title", "els => els.map(e => e.textContent)"
    )
    assert all("mean RSSI" in t for t in rssi_titles)
    await page.check("input[name='links'][value='residual']")
    await page.wait_for_function("document.querySelector('#legend-links').textContent.includes('residual')")
    titles = await page.eval_on_selector_all("#map line.link title", "els => els.map(e => e.textContent)")
    assert titles
    assert all("residual" in t for t in titles)
    await page.check("input[name='links'][value='none']")
    await page.wait_for_function("document.querySelectorAll('#map line.link').length === 0")
    assert log.errors == []


async def test_live_events_move_sensors_and_highlight_the_active_one(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    page, log = await open_page(url)
    await daemon.wait_subscribed()
    before = await page.get_attribute("#map g.sensor[data-id='3']", "transform")
    daemon.publish(
        "round", {"id": 2, "state": "running", "progress": {"nodes_total": 5, "nodes_done": 2, "active": 3}}
    )
    moved = positions_json(shift=1.5)
    moved["stage"] = "streaming"
    daemon.publish("positions", moved)
    await page.wait_for_selector("#map g.sensor.active[data-id='3']")
    await page.wait_for_function(
        "before => document.querySelector(\"#map g.sensor[data-id='3']\").getAttribute('transform') !== before",
        arg=before,
    )
    assert "sensor 3 active" in await page.inner_text("#round-state")
    assert await page.eval_on_selector("#round-progress", "e => e.value") == pytest.approx(0.4)
    assert await page.is_disabled("#start")
    assert "streaming" in await page.inner_text("#stage")
    daemon.publish("node", {"id": 2, "state": "failed"})
    await page.wait_for_selector("#map g.sensor.silent[data-id='2']")
    daemon.publish("round", {"id": 2, "state": "complete", "progress": {"nodes_total": 5, "nodes_done": 5}})
    await page.wait_for_function("!document.querySelector('#map g.sensor.active')")
    assert await page.is_enabled("#start")
    assert log.errors == []


async def test_start_and_stop_a_round_with_a_token(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    daemon.token = "s3cret"
    page, log = await open_page(url)
    await page.fill("#polls", "7")
    await page.click("#start")
    # 401: the page asks for the token, keeps it for the tab, and retries the start.
    await page.wait_for_selector("#token-box:not([hidden])")
    assert "token" in await page.inner_text("#round-error")
    await page.fill("#token", "s3cret")
    await page.click("#token-save")
    await page.wait_for_function(
        "document.querySelector('#round-state').textContent.startsWith('Round 1: running')"
    )
    assert daemon.posts[0] == ("start", {"polls": 7}, None)
    assert daemon.posts[1] == ("start", {"polls": 7}, "Bearer s3cret")
    assert await page.evaluate("sessionStorage.getItem('snapd.apiToken')") == "s3cret"
    await page.click("#stop")
    await page.wait_for_function("document.querySelector('#round-state').textContent.includes('stopped')")
    assert daemon.posts[2] == ("stop", {}, "Bearer s3cret")
    # Console errors here are the browser's own lines for the expected 401 answer, nothing else.
    assert all("401" in e for e in log.errors), log.errors


async def test_a_refused_start_says_why(open_page: PageOpener, canned: tuple[CannedDaemon, str]) -> None:
    daemon, url = canned
    daemon.rounds.append({"id": 1, "state": "complete", "progress": {}})
    page, log = await open_page(url)
    # Another client's round, not yet listed: a listed running round would disable the button
    # (the page reads the rounds again when its event stream opens, which may be after this).
    daemon.refuse_start = "a round is running"
    await page.click("#start")
    await page.wait_for_function(
        "document.querySelector('#round-error').textContent.includes('a round is running')"
    )
    assert all("409" in e for e in log.errors), log.errors


@pytest.mark.slow
async def test_link_down_and_daemon_unreachable_are_shown(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    page, _ = await open_page(f"{url}?health_ms=300")
    await daemon.wait_subscribed()
    daemon.link, daemon.link_reason = "down", "EOF"  # as a real daemon, health and the event agree
    daemon.publish("link", {"state": "down", "reason": "EOF"})
    # Whichever comes first, the event or the health poll, brings the reason.
    await page.wait_for_function(
        "document.querySelector('#banner[data-kind=\"link\"]')?.textContent.includes('relay is down (EOF)')"
    )
    await page.wait_for_selector("#link-state[data-state='down']")
    daemon.link, daemon.link_reason = "up", None
    daemon.publish("link", {"state": "up", "reason": "opened"})
    await page.wait_for_selector("#banner", state="hidden")
    # The event stream lost (and not coming back) while health still answers.
    await page.route("**/api/v1/events", lambda route: route.abort())
    daemon.end_streams()
    await page.wait_for_selector("#banner[data-kind='stream']")
    assert "Live updates are interrupted" in await page.inner_text("#banner")
    await page.unroute("**/api/v1/events")
    await page.wait_for_selector("#banner", state="hidden", timeout=scaled(40_000))
    # The health poll notices a daemon that no longer answers at all.
    await page.route("**/api/v1/**", lambda route: route.abort())
    await page.wait_for_selector("#banner[data-kind='daemon']", timeout=scaled(40_000))
    assert await page.get_attribute("#daemon-state", "data-state") == "down"
    assert "unreachable" in await page.inner_text("#banner")
    await page.unroute("**/api/v1/**")
    await page.wait_for_selector("#banner", state="hidden", timeout=scaled(40_000))


async def test_truth_overlay_toggles_and_hides_without_a_simulator(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    page, log = await open_page(url)
    await page.wait_for_selector("#truth-toggle:not([hidden])")
    assert await page.locator("#map .truth-mark").count() == 0
    await page.check("#show-truth")
    await page.wait_for_selector("#map .truth-mark")
    assert await page.locator("#map .truth-mark").count() == 5
    # In the relative frame the truth is shown in the same convention: sensor 1 at the origin.
    t1 = await page.get_attribute("#map .truth-mark[data-id='1']", "transform")
    s1 = await page.get_attribute("#map g.sensor[data-id='1']", "transform")
    assert t1 is not None
    assert s1 is not None
    assert [round(float(v)) for v in re.findall(r"[-\d.]+", t1)] == [
        round(float(v)) for v in re.findall(r"[-\d.]+", s1)
    ]
    # A simulated sensor that moves: the truth is read again with the next positions.
    daemon.truth_positions[3] = {"id": 4, "x": 2.5, "y": 5.0}
    await daemon.wait_subscribed()
    daemon.publish("positions", positions_json())
    await page.wait_for_function(
        "document.querySelector(\"#map .truth-mark[data-id='4'] title\").textContent.includes('true position (1.')"
    )
    await page.uncheck("#show-truth")
    await page.wait_for_function("document.querySelectorAll('#map .truth-mark').length === 0")
    daemon.truth = False
    page2, log2 = await open_page(url)
    await page2.wait_for_selector("#map g.sensor")
    assert await page2.is_hidden("#truth-toggle")
    assert log.errors == []
    assert log2.errors == []


async def test_table_sorts_and_copies_as_csv(open_page: PageOpener, canned: tuple[CannedDaemon, str]) -> None:
    _, url = canned
    page, log = await open_page(url)
    await page.wait_for_selector("#table tbody tr[data-id='5']")
    await page.click("#table th[data-key='x'] button")
    await page.wait_for_selector("#table th[data-key='x'][aria-sort='ascending']")
    ids = await page.eval_on_selector_all("#table tbody tr", "els => els.map(e => Number(e.dataset.id))")
    assert ids == [1, 4, 5, 3, 2, 6]  # by x ascending; sensor 6 has no position and goes last
    await page.click("#table th[data-key='x'] button")
    await page.wait_for_selector("#table th[data-key='x'][aria-sort='descending']")
    ids = await page.eval_on_selector_all("#table tbody tr", "els => els.map(e => Number(e.dataset.id))")
    assert ids == [2, 3, 5, 4, 1, 6]
    await page.click("#copy-csv")
    await page.wait_for_function("document.querySelector('#copy-state').textContent === 'Copied.'")
    csv = await page.evaluate("navigator.clipboard.readText()")
    lines = csv.split("\r\n")
    assert (
        lines[0]
        == "id,x,y,major,minor,status,flags,anchor,state,last_seen,battery,crb,offset,residual,mirror"
    )
    assert lines[1].startswith("2,5.100,0.000,")
    assert "not localizable,flip_ambiguous" in csv
    assert len([line for line in lines if line]) == 7
    assert log.errors == []


async def test_keyboard_and_phone_width(open_page: PageOpener, canned: tuple[CannedDaemon, str]) -> None:
    daemon, url = canned
    page, log = await open_page(url, width=390, height=844)
    await page.wait_for_selector("#map g.sensor")
    # Nothing wider than the phone: no sideways scrolling of the page itself.
    assert await page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
    # Tab walks through the controls, and the focused one shows an outline.
    focused: list[str] = []
    for _ in range(16):  # the skip link, 5 sensors, the zoom, the view controls, the round's
        await page.keyboard.press("Tab")
        focused.append(await page.evaluate("document.activeElement.id || document.activeElement.tagName"))
    assert "start" in focused
    await page.focus("#start")
    outline = await page.evaluate("getComputedStyle(document.activeElement).outlineStyle")
    assert outline == "solid"
    # A round starts from the keyboard alone.
    await page.keyboard.press("Enter")
    await page.wait_for_function("document.querySelector('#round-state').textContent.startsWith('Round 1')")
    assert daemon.posts == [("start", {"polls": 20}, None)]
    # The sensors are reachable and named for a screen reader.
    label = await page.get_attribute("#map g.sensor[data-id='4']", "aria-label")
    assert label is not None
    assert "not localizable" in label
    # A focused sensor keeps the focus while live updates redraw the map.
    await page.focus("#map g.sensor[data-id='3']")
    await daemon.wait_subscribed()
    daemon.publish("positions", positions_json(shift=0.7))
    await page.wait_for_function("document.querySelector(\"#map g.sensor[data-id='3']\").dataset.x === '5'")
    assert await page.evaluate("document.activeElement.dataset.id") == "3"
    assert log.errors == []


async def test_absolute_frame_marks_anchors_and_their_known_positions(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    daemon.anchors = [
        {"id": 1, "x": 1.0, "y": 1.0},
        {"id": 2, "x": 6.0, "y": 1.0},
        {"id": 3, "x": 5.5, "y": 7.0},
    ]
    daemon.positions["frame"] = "absolute"
    for node, truth in zip(daemon.positions["nodes"], TRUTH, strict=True):
        node["x"], node["y"] = truth["x"] + 0.1, truth["y"] - 0.1
    page, log = await open_page(url)
    await page.wait_for_selector("#map .anchors-known g", state="attached")
    assert "absolute (fitted to 3 anchors)" in await page.inner_text("#frame-name")
    anchored = await page.eval_on_selector_all(
        "#map g.sensor:has(rect.anchor)", "els => els.map(e => Number(e.dataset.id))"
    )
    assert sorted(anchored) == [1, 2, 3]
    assert await page.locator("#map .anchors-known g").count() == 3
    assert "sensor 3" in await page.inner_text("#anchors")
    # In the absolute frame the truth is drawn as it is, with no change of frame.
    await page.check("#show-truth")
    await page.wait_for_selector("#map .truth-mark", state="attached")
    t4 = await page.locator("#map .truth-mark[data-id='4'] title").text_content()
    assert t4 is not None
    assert "(1.50, 6.50)" in t4
    rows = await page.eval_on_selector_all(
        "#table tbody tr", "els => els.map(e => e.children[7].textContent)"
    )
    assert rows == ["yes", "yes", "yes", "", "", ""]
    assert log.errors == []


async def test_a_huge_ellipse_does_not_shrink_the_network(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    # What the estimator reports for a sensor the data do not fix: a covariance of (100 x span)^2.
    daemon.positions["nodes"][3]["cov"] = [[4.9e5, 0.0], [0.0, 4.9e5]]
    daemon.positions["nodes"][3]["flags"] = ["not_rigid"]
    page, log = await open_page(url)
    await page.wait_for_selector("#map g.sensor[data-id='4']")
    assert (await page.text_content("#scale-label") or "").endswith(" m")
    # Sensors 1 and 2 are 5.1 m apart: still far apart on an 1280 px wide page.
    xs = await page.eval_on_selector_all(
        "#map g.sensor",
        "els => Object.fromEntries(els.map(e => [e.dataset.id, e.getBoundingClientRect().x]))",
    )
    assert xs["2"] - xs["1"] > 200
    label = await page.get_attribute("#map g.sensor[data-id='4']", "aria-label")
    assert label is not None
    assert "not localizable (not rigid)" in label
    assert log.errors == []


async def test_what_the_estimator_computed_is_shown_and_explained(
    open_page: PageOpener, canned: tuple[CannedDaemon, str]
) -> None:
    daemon, url = canned
    page, log = await open_page(url)
    row = "#table tbody tr[data-id='5']"
    await page.wait_for_selector(row)
    cells = await page.eval_on_selector_all(f"{row} > *", "els => els.map(e => e.textContent)")
    header = await page.eval_on_selector_all("#table th button", "els => els.map(e => e.textContent)")
    values = dict(zip(header, cells, strict=True))
    assert (values["bound (m)"], values["offset (dB)"], values["residual RMS"]) == ("0.350", "6.4", "3.20")
    # Tooltips: each flag says why, the offsets cell gives transmit and receive, headers say what they mean.
    flags_title = await page.get_attribute(f"{row} td:nth-child(7)", "title") or ""
    assert "biased: its radio is off the calibration: transmits +6.1 dB" in flags_title
    assert "outlier: its readings disagree" in flags_title
    assert "transmit 6.1 ± 1.2 dB" in (await page.get_attribute(f"{row} td:nth-child(13)", "title") or "")
    assert "Cramér-Rao" in (await page.get_attribute("#table th[data-key='crb'] button", "title") or "")
    on_map = await page.text_content("#map g.sensor[data-id='5'] > title") or ""
    assert "Cramér-Rao bound 0.35 m" in on_map
    assert "biased: its radio is off the calibration" in on_map
    # The frame line gives the mirror image's probability; the scale is known: no note.
    assert "mirror image: 4.0 % likely" in await page.inner_text("#frame-name")
    assert await page.is_hidden("#scale-note")
    # A default calibration with no anchors: the page says the scale is not known.
    unknown = positions_json()
    unknown["scale_known"] = False
    daemon.publish("positions", unknown)
    await page.wait_for_selector("#scale-note", state="visible")
    assert "Scale unknown" in await page.inner_text("#scale-note")
    assert log.errors == []
