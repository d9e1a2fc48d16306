"""Every route of the JSON API on the real app, through a FakeService."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from snapd.domain import Anchor, Sample
from snapd.estimator import Calibration
from tests.http_api.conftest import Client
from tests.http_api.fake_service import FakeService


async def test_health_nodes_positions(client: Client) -> None:
    health = await (await client.get("/api/v1/health")).json()
    assert (health["status"], health["link"], health["serial"]) == ("ok", "up", "sim://paper-exp1")
    nodes = (await (await client.get("/api/v1/nodes")).json())["nodes"]
    assert [n["id"] for n in nodes] == [1, 2, 3, 4]
    assert nodes[0]["last_seen"] == "2026-12-12T08:00:00Z"
    positions = await (await client.get("/api/v1/positions")).json()
    assert (positions["frame"], positions["stage"], positions["updated_at"]) == (
        "relative",
        "streaming",
        "2026-12-12T08:00:00Z",
    )
    assert positions["nodes"][2] == {
        "id": 3,
        "x": 1.0,
        "y": 3.0,
        "cov": [[0.09, 0.01], [0.01, 0.16]],
        "localizable": True,
        "flags": [],
        "flag_reasons": {},
    }


JSON = {"Content-Type": "application/json"}


async def test_round_lifecycle(client: Client, service: FakeService) -> None:
    started = await client.post("/api/v1/rounds", json={"polls": 5, "give_up": 2})
    assert started.status == 202
    body = await started.json()
    assert (body["id"], body["state"], body["polls"], body["give_up"]) == (1, "running", 5, 2)
    clash = await client.post("/api/v1/rounds", json={})
    assert clash.status == 409
    assert await clash.json() == {"error": "conflict", "detail": "round 1 is running"}
    assert (await client.get("/api/v1/rounds/1/positions")).status == 409
    service.finish(1, [Sample(tx=2, rx=1, rssi=-50.0 - k, seq=k, t=1.0 + k, round=1) for k in range(5)])
    done = await (await client.get("/api/v1/rounds/1")).json()
    assert done["state"] == "complete"
    final = await (await client.get("/api/v1/rounds/1/positions")).json()
    assert (final["stage"], final["round"]) == ("final", 1)
    # JSON Schema's integers include 3.0.
    assert (await (await client.post("/api/v1/rounds/1/stop", json={})).json())["state"] == "complete"
    # An empty body (still announced as JSON) takes the defaults.
    second = await client.post("/api/v1/rounds", data=b"", headers=JSON)
    assert (second.status, (await second.json())["polls"]) == (202, 20)
    stopped = await client.post("/api/v1/rounds/2/stop", data=b"", headers=JSON)
    assert (stopped.status, (await stopped.json())["state"]) == (200, "stopped")
    listed = (await (await client.get("/api/v1/rounds")).json())["rounds"]
    assert [(r["id"], r["state"]) for r in listed] == [(2, "stopped"), (1, "complete")]


async def test_rounds_are_paged_newest_first(client: Client, service: FakeService) -> None:
    for k in range(1, 8):
        await client.post("/api/v1/rounds", json={"polls": k})
        service.finish(k, [])
    first = await (await client.get("/api/v1/rounds")).json()
    assert (len(first["rounds"]), first["total"], first["next"]) == (7, 7, None)  # default limit 100
    seen, after, pages = [], "", 0
    while True:
        page = await (await client.get(f"/api/v1/rounds?limit=3{after}")).json()
        assert page["total"] == 7
        seen += [r["id"] for r in page["rounds"]]
        pages += 1
        if page["next"] is None:
            break
        after = f"&after={page['next']}"
    assert (pages, seen) == (3, [7, 6, 5, 4, 3, 2, 1])
    # A page that ends exactly at the oldest round says there is no next one.
    exact = await (await client.get("/api/v1/rounds?limit=7")).json()
    assert (len(exact["rounds"]), exact["next"]) == (7, None)
    assert (await (await client.get("/api/v1/rounds?after=1")).json())["rounds"] == []
    for query, field in (("limit=0", "limit"), ("limit=1001", "limit"), ("after=x", "after")):
        bad = await client.get(f"/api/v1/rounds?{query}")
        assert bad.status == 422, query
        assert [p["field"] for p in (await bad.json())["detail"]] == [field]


async def test_no_round_while_the_link_is_down(client: Client, service: FakeService) -> None:
    service.link_up = False
    answer = await client.post("/api/v1/rounds", json={"polls": 3})
    assert answer.status == 409
    assert (await answer.json())["detail"] == "the serial link is down"


async def test_measurements_paging(client: Client, service: FakeService) -> None:
    await client.post("/api/v1/rounds", json={})
    service.finish(
        1,
        [
            Sample(tx=1 + k % 2, rx=2 - k % 2, rssi=-60.0, seq=k, t=float(k), round=1, channel=11 + k // 4)
            for k in range(7)
        ],
    )
    seen, after, pages = [], "", 0
    while True:
        page = await (await client.get(f"/api/v1/measurements?round=1&limit=3{after}")).json()
        assert page["total"] == 7
        seen += page["samples"]
        pages += 1
        if page["next"] is None:
            break
        after = f"&after={page['next']}"
    assert pages == 3
    assert [s["seq"] for s in seen] == list(range(7))
    assert set(seen[0]) == {"tx", "rx", "rssi", "kind", "seq", "t", "battery_mv", "tx_power", "channel"}
    assert [s["channel"] for s in seen] == [11, 11, 11, 11, 12, 12, 12]
    bad = await client.get("/api/v1/measurements?round=1&after=zz")
    assert (bad.status, (await bad.json())["error"]) == (422, "invalid_request")
    assert (await client.get("/api/v1/measurements?round=9")).status == 404


async def test_query_nearest_and_distance(client: Client) -> None:
    nearest = await (await client.get("/api/v1/query/nearest?x=3.5&y=0.5")).json()
    assert nearest["nearest"]["id"] == 2
    assert nearest["nearest"]["distance"] == pytest.approx(math.hypot(0.5, 0.5))
    assert nearest["nearest"]["distance_sd"] == pytest.approx(0.2 * math.sqrt(0.5))
    assert nearest["excluded"] == [4]
    d = await (await client.get("/api/v1/query/distance?a=1&b=2")).json()
    assert (d["distance"], d["distance_sd"]) == (4.0, pytest.approx(0.2))
    missing = await client.get("/api/v1/query/distance?a=1&b=4")
    assert (missing.status, (await missing.json())["detail"]) == (
        404,
        "sensor 4 is not localizable (too_few_links)",
    )


async def test_query_within_and_region(client: Client) -> None:
    within = await (await client.get("/api/v1/query/within?x=0&y=0&r=3.5")).json()
    assert [n["id"] for n in within["nodes"]] == [1, 3]
    assert within["nodes"][0]["p_inside"] == 1.0
    assert 0.5 < within["nodes"][1]["p_inside"] < 1.0
    region = await (await client.get("/api/v1/query/region?xmin=-1&ymin=-1&xmax=5&ymax=1")).json()
    assert [n["id"] for n in region["nodes"]] == [1, 2]
    # A maximum below its minimum is refused, naming it (it used to be swapped silently).
    flipped = await client.get("/api/v1/query/region?xmin=5&ymin=-1&xmax=-1&ymax=1")
    assert flipped.status == 422
    assert (await flipped.json())["detail"] == [{"field": "xmax", "problem": "xmax (-1) is below xmin (5)"}]
    upside = await client.get("/api/v1/query/region?xmin=-1&ymin=1&xmax=5&ymax=-1")
    assert (await upside.json())["detail"] == [{"field": "ymax", "problem": "ymax (-1) is below ymin (1)"}]
    # an empty box of zero width is a box
    assert (await client.get("/api/v1/query/region?xmin=0&ymin=-1&xmax=0&ymax=1")).status == 200


@pytest.mark.parametrize(
    ("body", "field", "says"),
    [
        ({"unit": "dbm", "a": 5.0}, "a", "must be negative in dbm"),
        ({"unit": "adc", "a": -30.0, "c": 300.0}, "a", "must be positive in adc"),
        ({"unit": "adc", "c": 300.0}, "a", "must be positive in adc"),  # the dbm default a is no adc slope
        ({"unit": "dbm", "nodes": {"4": {"a": 12.0}}}, "nodes.4.a", "must be negative in dbm"),
        ({"nodes": {"70000": {"c": -40.0}}}, "nodes", "sensor id 70000 is outside 1..65534"),
        ({"channels": {"0": {"c": -40.0}}}, "channels.0.[key]", "should match pattern"),
        ({"channels": {"3": {"c": "loud"}}}, "channels.3.c", "number"),
        ({"channels": {"3": {}}}, "channels.3.c", "required"),
    ],
)
async def test_a_calibration_against_physics_is_422_naming_the_field(
    client: Client, service: FakeService, body: dict[str, object], field: str, says: str
) -> None:
    answer = await client.put("/api/v1/calibration", json=body)
    assert answer.status == 422, await answer.text()
    [problem] = (await answer.json())["detail"]
    assert problem["field"] == field
    assert says in problem["problem"]
    assert service.calibration == Calibration()  # unchanged


async def test_delete_calibration_goes_back(client: Client, service: FakeService) -> None:
    assert (await client.put("/api/v1/calibration", json={"a": -30.0, "c": -45.0})).status == 200
    answer = await client.delete("/api/v1/calibration")
    assert answer.status == 200
    assert (await answer.json())["a"] == -23.0
    assert service.calibration == Calibration()


async def test_calibration_round_trip(client: Client, service: FakeService) -> None:
    body = {"unit": "adc", "a": 30.0, "b": 1.0, "c": 300.0, "sigma_db": 5.0, "nodes": {"5": {"c": 310.0}}}
    put = await client.put("/api/v1/calibration", json=body)
    assert put.status == 200
    assert service.calibration.unit == "adc"
    assert service.calibration.nodes[5].c == 310.0
    got = await (await client.get("/api/v1/calibration")).json()
    assert got["nodes"] == {"5": {"a": None, "b": None, "c": 310.0, "tx_offset_db": 0.0}}
    assert got["channels"] == {}
    tuned = await client.put("/api/v1/calibration", json={**body, "channels": {"11": {"c": 296.0}}})
    assert tuned.status == 200, await tuned.text()
    assert service.calibration.channel_offset(11) == -4.0
    assert (await (await client.get("/api/v1/calibration")).json())["channels"] == {"11": {"c": 296.0}}
    flat = await client.put("/api/v1/calibration", json={**body, "a": 0.0})
    assert flat.status == 422
    assert (await flat.json())["detail"] == [
        {"field": "a", "problem": "a = 0 means RSSI does not depend on distance"}
    ]
    before = await (await client.get("/api/v1/calibration")).json()
    for nonsense in ({**body, "a": 1e-300}, {**body, "channels": {"999": {"c": 296.0}}}):
        refused = await client.put("/api/v1/calibration", json=nonsense)
        assert refused.status == 422, await refused.text()
        assert await (await client.get("/api/v1/calibration")).json() == before
    detail = (await (await client.put("/api/v1/calibration", json={**body, "a": 1e-300})).json())["detail"]
    assert detail[0]["field"] == "a"
    assert "too flat" in detail[0]["problem"]


async def test_anchors_round_trip(client: Client, service: FakeService) -> None:
    anchors = [{"id": 1, "x": 0.0, "y": 0.0}, {"id": 7, "x": 10.0, "y": -3.5}, {"id": 8, "x": 0.0, "y": 6.0}]
    assert (await client.put("/api/v1/anchors", json=anchors)).status == 200
    assert service.anchors == [Anchor(1, 0.0, 0.0), Anchor(7, 10.0, -3.5), Anchor(8, 0.0, 6.0)]
    assert await (await client.get("/api/v1/anchors")).json() == anchors
    twice = await client.put("/api/v1/anchors", json=[anchors[0], anchors[0]])
    assert (twice.status, (await twice.json())["detail"][0]["problem"]) == (422, "sensor 1 is listed twice")
    # DELETE: back to none (the relative frame)
    gone = await client.delete("/api/v1/anchors")
    assert (gone.status, await gone.json()) == (200, [])
    assert service.anchors == []
    assert (await client.put("/api/v1/anchors", json=[])).status == 200


async def _anchor_problem(client: Client, anchors: list[dict[str, float]]) -> str:
    answer = await client.put("/api/v1/anchors", json=anchors)
    assert answer.status == 422, await answer.text()
    detail = (await answer.json())["detail"]
    assert detail[0]["field"] == "(body)"
    problem: str = detail[0]["problem"]
    return problem


async def test_anchors_that_cannot_fix_a_frame_are_422_saying_why(
    client: Client, service: FakeService
) -> None:
    same = [{"id": k, "x": 0.0, "y": 0.0} for k in (1, 2, 3)]
    assert "sensors 1 and 2 are both at (0, 0)" in await _anchor_problem(client, same)
    two = [{"id": 1, "x": 0.0, "y": 0.0}, {"id": 2, "x": 5.0, "y": 0.0}]
    assert (await _anchor_problem(client, two)).startswith("too few anchors: 2 given")
    assert (await _anchor_problem(client, two[:1])).startswith("too few anchors: 1 given")
    line = [{"id": k, "x": 1.0 * k, "y": 2.0 * k + 1.0} for k in (1, 2, 3, 4)]
    assert "the 4 anchors lie on one line" in await _anchor_problem(client, line)
    assert service.anchors == []  # nothing was stored
    # off the line by a centimetre over 8 m: a frame, if a weak one
    near = [*line[:3], {"id": 4, "x": 4.0, "y": 9.01}]
    assert (await client.put("/api/v1/anchors", json=near)).status == 200


async def test_truth_only_in_simulation(client: Client, service: FakeService) -> None:
    assert len(await (await client.get("/api/v1/sim/truth")).json()) == 3
    service.simulated = False
    assert (await client.get("/api/v1/sim/truth")).status == 404


async def test_the_page_and_static_files(client: Client) -> None:
    page = await client.get("/")
    assert page.status == 200
    assert page.content_type == "text/html"
    assert "snapd" in await page.text()
    assert page.headers["Cache-Control"] == "no-cache"
    module = await client.get("/static/js/main.js")
    assert module.status == 200
    assert module.headers["Cache-Control"] == "no-cache"  # revalidated: no stale module after an upgrade
    again = await client.get(
        "/static/js/main.js", headers={"If-Modified-Since": module.headers["Last-Modified"]}
    )
    assert again.status == 304
    api = await client.get("/api/v1/health")
    assert api.headers.get("Cache-Control") != "no-cache"


async def test_queries_on_a_past_round(client: Client, service: FakeService) -> None:
    await client.post("/api/v1/rounds", json={})
    assert (await client.get("/api/v1/query/distance?a=1&b=2&round=1")).status == 409  # no final yet
    service.finish(1, [])
    service.current = replace(service.current, nodes=service.current.nodes[:1], round=None)
    d = await (await client.get("/api/v1/query/distance?a=1&b=2&round=1")).json()
    assert (d["round"], d["stage"], d["distance"]) == (1, "final", 4.0)
    assert (await client.get("/api/v1/query/distance?a=1&b=2")).status == 404  # the latest lack sensor 2
    assert (await client.get("/api/v1/query/nearest?x=0&y=0&round=5")).status == 404


async def test_get_calibration_shows_values_a_put_would_refuse(client: Client, service: FakeService) -> None:
    # A calibration file may hold anything finite; showing it must never fail.
    service.calibration = Calibration(unit="adc", a=5000.0, c=2e5)
    got = await (await client.get("/api/v1/calibration")).json()
    assert (got["a"], got["c"]) == (5000.0, 2e5)
    refused = await client.put("/api/v1/calibration", json={"a": 5000.0})
    assert refused.status == 422


async def test_get_anchors_shows_what_a_file_allowed(client: Client, service: FakeService) -> None:
    service.anchors = [Anchor(70000, 2e6, 0.0)]  # beyond what a PUT accepts
    assert await (await client.get("/api/v1/anchors")).json() == [{"id": 70000, "x": 2e6, "y": 0.0}]
    assert (await client.put("/api/v1/anchors", json=[{"id": 70000, "x": 0, "y": 0}])).status == 422


async def test_a_whole_float_is_an_integer(client: Client) -> None:
    started = await client.post("/api/v1/rounds", json={"polls": 3.0, "give_up": 1.0})
    assert (started.status, (await started.json())["polls"]) == (202, 3)
