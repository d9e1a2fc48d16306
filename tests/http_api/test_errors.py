"""Bad requests to every endpoint: JSON errors with a 4xx, never a 5xx; auth; size limit."""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from snapd.config import load_settings
from snapd.errors import ConfigError
from snapd.http import make_app
from snapd.http.routes import ENDPOINTS, Endpoint
from tests.http_api.conftest import Client
from tests.http_api.fake_service import FakeService


async def _error(client: Client, method: str, path: str, status: int, **kwargs: object) -> dict[str, object]:
    answer = await client.request(method, path, **kwargs)  # type: ignore[arg-type]
    assert answer.status == status, await answer.text()
    assert answer.content_type == "application/json"
    body = await answer.json()
    assert set(body) == {"error", "detail"}
    return body  # type: ignore[no-any-return]


BAD_REQUESTS = [
    ("GET", "/api/v1/rounds/abc", 404, {}),
    ("GET", "/api/v1/rounds/99", 404, {}),
    ("GET", "/api/v1/rounds/%C2%B2", 404, {}),
    ("POST", "/api/v1/rounds/99/stop", 404, {"json": {}}),
    ("GET", "/api/v1/rounds/99/positions", 404, {}),
    ("POST", "/api/v1/rounds", 422, {"json": {"polls": 0}}),
    ("POST", "/api/v1/rounds", 422, {"json": {"polls": "many"}}),
    ("POST", "/api/v1/rounds", 422, {"json": {"colour": "red"}}),
    ("POST", "/api/v1/rounds", 422, {"json": [1, 2]}),
    ("POST", "/api/v1/rounds", 400, {"data": b"{nope", "headers": {"Content-Type": "application/json"}}),
    ("POST", "/api/v1/rounds", 400, {"data": b"\xff\xfe", "headers": {"Content-Type": "application/json"}}),
    ("POST", "/api/v1/rounds", 415, {"data": b"polls=3", "headers": {"Content-Type": "text/plain"}}),
    ("POST", "/api/v1/rounds/1/stop", 400, {"data": b"[", "headers": {"Content-Type": "application/json"}}),
    ("GET", "/api/v1/measurements", 422, {}),
    ("GET", "/api/v1/measurements?round=-1", 422, {}),
    ("GET", "/api/v1/measurements?round=1&limit=0", 422, {}),
    ("GET", "/api/v1/measurements?round=1&limit=100000", 422, {}),
    ("GET", "/api/v1/query/nearest?x=1", 422, {}),
    ("GET", "/api/v1/query/nearest?x=nan&y=0", 422, {}),
    ("GET", "/api/v1/query/nearest?x=inf&y=0", 422, {}),
    ("GET", "/api/v1/query/within?x=0&y=0&r=-1", 422, {}),
    ("GET", "/api/v1/query/region?xmin=0&ymin=0&xmax=1", 422, {}),
    ("GET", "/api/v1/query/distance?a=1&b=x", 422, {}),
    ("GET", "/api/v1/query/distance?a=0&b=1", 422, {}),
    ("GET", "/api/v1/query/distance?a=1&b=99", 404, {}),
    ("PUT", "/api/v1/calibration", 422, {"data": b"", "headers": {"Content-Type": "application/json"}}),
    ("PUT", "/api/v1/calibration", 422, {"json": {"sigma_db": -1}}),
    (
        "PUT",
        "/api/v1/calibration",
        422,
        {"data": b'{"a": NaN}', "headers": {"Content-Type": "application/json"}},
    ),
    ("PUT", "/api/v1/calibration", 422, {"json": {"nodes": {"x": {}}}}),
    ("PUT", "/api/v1/calibration", 422, {"json": {"unit": "volts"}}),
    ("PUT", "/api/v1/anchors", 422, {"json": {"id": 1}}),
    ("PUT", "/api/v1/anchors", 422, {"json": [{"id": 1, "x": 0.0, "y": False}]}),
    ("PUT", "/api/v1/calibration", 422, {"json": {"c": False}}),
    ("POST", "/api/v1/rounds", 422, {"json": {"polls": "5"}}),
    ("POST", "/api/v1/rounds", 422, {"json": {"polls": True}}),
    ("POST", "/api/v1/rounds", 422, {"json": {"polls": 2.5}}),
    ("GET", "/api/v1/query/distance?a=1&b=2&round=99999999999999999999", 422, {}),
    ("GET", "/api/v1/measurements?round=1&after=", 422, {}),
    ("GET", "/api/v1/rounds?limit=0", 422, {}),
    ("GET", "/api/v1/rounds?limit=1001", 422, {}),
    ("GET", "/api/v1/rounds?limit=ten", 422, {}),
    ("GET", "/api/v1/rounds?after=-1", 422, {}),
    ("GET", "/api/v1/rounds?after=1234567890123", 422, {}),
    ("GET", "/api/v1/rounds?after=", 422, {}),
    ("PUT", "/api/v1/calibration", 422, {"json": {"nodes": {"x-other": {}}}}),
    ("PUT", "/api/v1/anchors", 422, {"json": [{"id": 1, "x": 0}]}),
    ("PUT", "/api/v1/anchors", 422, {"json": [{"id": -1, "x": 0, "y": 0}]}),
    ("GET", "/api/v1/nope", 404, {}),
    ("GET", "/nope", 404, {}),
    ("DELETE", "/api/v1/health", 405, {}),
    ("POST", "/api/v1/positions", 405, {}),
    ("PATCH", "/api/v1/anchors", 405, {}),
    ("PUT", "/api/v1/events", 405, {}),
]


@pytest.mark.parametrize(("method", "path", "status", "kwargs"), BAD_REQUESTS)
async def test_bad_requests_get_json_errors(
    client: Client, method: str, path: str, status: int, kwargs: dict[str, object]
) -> None:
    await _error(client, method, path, status, **kwargs)


def test_every_endpoint_has_a_bad_request_above() -> None:
    covered = {(m, p.split("?")[0]) for m, p, _, _ in BAD_REQUESTS}

    def matches(method: str, template: str) -> bool:
        prefix = template.split("{")[0]
        return any(
            m == method and (p == template or ("{" in template and p.startswith(prefix))) for m, p in covered
        )

    missing = [
        (e.method, e.path)
        for e in ENDPOINTS
        if e.body or e.query or "{" in e.path
        if not matches(e.method, e.path)
    ]
    assert missing == []


@pytest.mark.parametrize(
    ("path", "field"),
    [
        ("/api/v1/measurements?round=1&round=2", "round"),
        ("/api/v1/rounds?limit=1&limit=2", "limit"),
        ("/api/v1/query/nearest?x=1&x=2&y=0", "x"),
        ("/api/v1/query/distance?a=1&b=2&round=1&round=1", "round"),
    ],
)
async def test_a_parameter_given_twice_is_a_422_naming_it(client: Client, path: str, field: str) -> None:
    body = await _error(client, "GET", path, 422)
    detail = body["detail"]
    assert isinstance(detail, list)
    assert [d["field"] for d in detail] == [field]
    assert "give it once" in detail[0]["problem"]


async def test_an_unknown_parameter_given_twice_is_still_ignored(client: Client) -> None:
    answer = await client.get("/api/v1/rounds?_=1&_=2")
    assert answer.status == 200


async def test_405_says_what_is_allowed(client: Client) -> None:
    answer = await client.patch("/api/v1/anchors", json=[])
    assert answer.status == 405
    assert set(answer.headers["Allow"].split(",")) >= {"GET", "PUT", "DELETE"}


async def test_a_body_over_the_limit_is_413(client: Client) -> None:
    big = json.dumps({"polls": 3, "pad": "x" * 5000}).encode()
    body = await _error(
        client, "POST", "/api/v1/rounds", 413, data=big, headers={"Content-Type": "application/json"}
    )
    assert "4096 bytes" in str(body["detail"])


async def test_a_chunked_body_over_the_limit_is_413(client: Client) -> None:
    async def chunks() -> AsyncIterator[bytes]:
        for _ in range(10):
            yield b" " * 1000

    await _error(
        client, "PUT", "/api/v1/anchors", 413, data=chunks(), headers={"Content-Type": "application/json"}
    )


async def test_a_bug_is_a_logged_json_500(
    client: Client, service: FakeService, caplog: pytest.LogCaptureFixture
) -> None:
    service.fail_positions = True
    with caplog.at_level(logging.ERROR, logger="snapd.http"):
        body = await _error(client, "GET", "/api/v1/positions", 500)
    assert body["error"] == "internal_error"
    assert "estimator exploded" in caplog.text
    metrics = await (await client.get("/metrics")).text()
    assert "snapd_http_internal_errors_total 1.0" in metrics.splitlines()


async def test_the_token_guards_every_state_change(token_client: Client) -> None:
    for method, path in [
        ("POST", "/api/v1/rounds"),
        ("POST", "/api/v1/rounds/1/stop"),
        ("PUT", "/api/v1/calibration"),
        ("PUT", "/api/v1/anchors"),
        ("DELETE", "/api/v1/calibration"),
        ("DELETE", "/api/v1/anchors"),
    ]:
        body = await _error(token_client, method, path, 401, json={})
        assert body["error"] == "unauthorized"
        await _error(token_client, method, path, 401, json={}, headers={"Authorization": "Bearer wrong"})
    answer = await token_client.post("/api/v1/rounds", json={}, headers={"Authorization": "Bearer s3cret"})
    assert answer.status == 202
    # Reading needs no token.
    assert (await token_client.get("/api/v1/positions")).status == 200
    assert (await token_client.post("/api/v1/rounds")).headers["WWW-Authenticate"].startswith("Bearer")


async def test_a_daemon_error_is_a_503_with_its_message(client: Client, service: FakeService) -> None:
    service.store_full = True
    body = await _error(client, "POST", "/api/v1/rounds", 503, json={})
    assert body == {"error": "unavailable", "detail": "/state/snapd.sqlite3: no space left"}
    assert (
        "snapd_http_internal_errors_total 0.0" in (await (await client.get("/metrics")).text()).splitlines()
    )


def test_no_app_off_loopback_without_a_token(service: FakeService) -> None:
    unsafe = load_settings(None, env={}, overrides={"http.api_token": "t", "http.listen": "0.0.0.0:80"})
    unsafe = unsafe.model_copy(update={"http": unsafe.http.model_copy(update={"api_token": ""})})
    with pytest.raises(ConfigError, match=r"http\.listen: 0\.0\.0\.0 is not a loopback address"):
        make_app(service, unsafe)


_METHODS = st.sampled_from(["GET", "POST", "PUT", "DELETE", "HEAD", "OPTIONS", "PATCH"])
_SEGMENT = st.sampled_from(
    [
        "api",
        "v1",
        "rounds",
        "1",
        "0",
        "-1",
        "stop",
        "positions",
        "query",
        "nearest",
        "within",
        "region",
        "distance",
        "measurements",
        "calibration",
        "anchors",
        "nodes",
        "health",
        "sim",
        "truth",
        "%00",
        "..",
        "x",
    ]
)
_PARAM = st.tuples(
    st.sampled_from(
        ["x", "y", "r", "a", "b", "round", "after", "limit", "xmin", "xmax", "ymin", "ymax", "z"]
    ),
    st.one_of(
        st.text(max_size=8),
        st.integers(-5, 70000).map(str),
        st.sampled_from(["nan", "1e309", "0.5", "1e6", "-1e6", "1e-300", "1e308", "5e5"]),
    ),
)


def _json_values(depth: int) -> st.SearchStrategy[object]:
    """JSON values nested up to ``depth`` levels (spelled out: st.recursive's lambda check
    misfires under some test orders and warns, and warnings are errors here)."""
    leaf: st.SearchStrategy[object] = st.one_of(
        st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.floats(), st.text(max_size=5)
    )
    if depth == 0:
        return leaf
    inner = _json_values(depth - 1)
    return st.one_of(
        leaf, st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    )


_BODY = st.one_of(
    st.none(),
    st.binary(max_size=64),
    _json_values(depth=2).map(lambda v: json.dumps(v).encode()),
)


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(
    method=_METHODS,
    segments=st.lists(_SEGMENT, min_size=1, max_size=5),
    params=st.lists(_PARAM, max_size=4),
    body=_BODY,
)
async def test_no_input_gives_a_5xx(
    client: Client, method: str, segments: list[str], params: list[tuple[str, str]], body: bytes | None
) -> None:
    path = "/" + "/".join(segments)
    answer = await client.request(
        method, path, params=params, data=body, headers={"Content-Type": "application/json"}
    )
    assert answer.status < 500, (method, path, params, body, await answer.text())
    if answer.status >= 400 and method != "HEAD":
        assert set(await answer.json()) == {"error", "detail"}


@settings(max_examples=300, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(
    endpoint=st.sampled_from(ENDPOINTS),
    round_id=st.sampled_from(["1", "2", "0", "99999999999999", "x", "-1"]),
    params=st.lists(_PARAM, max_size=6),
    body=_BODY,
)
async def test_no_input_to_any_endpoint_gives_a_5xx(
    client: Client, endpoint: Endpoint, round_id: str, params: list[tuple[str, str]], body: bytes | None
) -> None:
    """Every route with random parameters and bodies (some of them valid): never a 5xx."""
    await client.post("/api/v1/rounds", json={})  # round 1 exists (running), so ids can match
    path = endpoint.path.replace("{id}", round_id)
    answer = await client.request(
        endpoint.method, path, params=params, data=body, headers={"Content-Type": "application/json"}
    )
    assert answer.status < 500, (endpoint.method, path, params, body, await answer.text())
    if answer.status >= 400:
        assert set(await answer.json()) == {"error", "detail"}
