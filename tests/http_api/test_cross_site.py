"""Writes a web page can send cross-site are refused (403 on a foreign Origin, 415 without
Content-Type: application/json), and bodies are parsed within limits (400 naming the limit).

The real app over real loopback HTTP (pytest-aiohttp's server on 127.0.0.1), on a FakeService.
"""

from __future__ import annotations

import io

import pytest

from snapd.config import load_settings
from snapd.http import make_app
from snapd.http.bodies import MAX_DEPTH, MAX_VALUES
from snapd.http.routes import ENDPOINTS
from tests.http_api.conftest import Client, ClientMaker
from tests.http_api.fake_service import FakeService

JSON = {"Content-Type": "application/json"}
WRITES = sorted(
    (e.method, e.path.replace("{id}", "1")) for e in ENDPOINTS if e.method in ("POST", "PUT", "DELETE")
)
BODY_WRITES = [(m, p) for m, p in WRITES if m in ("POST", "PUT")]


async def _rounds(client: Client) -> int:
    total: int = (await (await client.get("/api/v1/rounds")).json())["total"]
    return total


@pytest.mark.parametrize(("method", "path"), BODY_WRITES)
@pytest.mark.parametrize(
    "headers",
    [{}, {"Content-Type": "text/plain"}, {"Content-Type": "application/x-www-form-urlencoded"}],
    ids=["no content type", "text/plain", "form"],
)
async def test_a_write_without_json_content_type_is_415_even_empty(
    client: Client, method: str, path: str, headers: dict[str, str]
) -> None:
    # What a cross-site form or a no-cors fetch can send: no body, or a "simple" content type.
    for data in (None, b"", b"{}"):
        answer = await client.request(
            method, path, data=data, headers=headers, skip_auto_headers=["Content-Type"]
        )
        assert answer.status == 415, await answer.text()
        body = await answer.json()
        assert body["error"] == "unsupported_media_type"
        assert "Content-Type: application/json" in body["detail"]
    assert await _rounds(client) == 0


async def test_an_empty_body_announced_as_json_is_read_as_the_defaults(client: Client) -> None:
    answer = await client.post("/api/v1/rounds", data=b"", headers=JSON)
    assert (answer.status, (await answer.json())["polls"]) == (202, 20)
    # charset and case do not matter
    stop = await client.post(
        "/api/v1/rounds/1/stop", data=b"", headers={"Content-Type": "Application/JSON; charset=utf-8"}
    )
    assert stop.status == 200


@pytest.mark.parametrize(("method", "path"), WRITES)
@pytest.mark.parametrize(
    "origin", ["http://evil.example", "null", "http://127.0.0.1:1", "https://127.0.0.1", "not an origin"]
)
async def test_a_foreign_origin_is_403_before_anything_else(
    client: Client, method: str, path: str, origin: str
) -> None:
    # Checked before the content type: without one, still 403.
    for headers in ({"Origin": origin, **JSON}, {"Origin": origin}):
        answer = await client.request(
            method, path, data=b"{}", headers=headers, skip_auto_headers=["Content-Type"]
        )
        assert answer.status == 403, await answer.text()
        body = await answer.json()
        assert body["error"] == "forbidden"
        assert "http.allowed_origins" in body["detail"]
    assert await _rounds(client) == 0


async def test_reads_from_any_origin_are_answered(client: Client) -> None:
    # A page elsewhere cannot read the answer (no CORS headers), but a read changes nothing.
    answer = await client.get("/api/v1/health", headers={"Origin": "http://evil.example"})
    assert answer.status == 200
    assert "Access-Control-Allow-Origin" not in answer.headers


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "[::1]", "LOCALHOST"])
async def test_the_daemons_own_origin_on_loopback_is_accepted_under_each_name(
    client: Client, host: str
) -> None:
    port = client.server.port
    answer = await client.post(
        "/api/v1/rounds", json={"polls": 3}, headers={"Origin": f"http://{host}:{port}"}
    )
    assert answer.status == 202, await answer.text()


async def test_the_own_origin_is_never_taken_from_the_host_header(client: Client) -> None:
    # DNS rebinding: a page at http://evil.example:PORT whose name now points at 127.0.0.1 sends
    # Host: evil.example:PORT and Origin: http://evil.example:PORT, which agree with each other.
    port = client.server.port
    rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
    answer = await client.post("/api/v1/rounds", json={}, headers=rebound)
    assert answer.status == 403
    assert await _rounds(client) == 0


READS = sorted(
    {e.path.replace("{id}", "1") for e in ENDPOINTS if e.method == "GET" and "events" not in e.path}
)


@pytest.mark.parametrize("path", READS)
async def test_a_rebound_host_cannot_read_either(client: Client, path: str) -> None:
    # The same rebinding page reads with GET: same-origin for its browser, so no CORS stops it.
    port = client.server.port
    answer = await client.get(path, headers={"Host": f"evil.example:{port}"})
    assert answer.status == 403, await answer.text()
    body = await answer.json()
    assert body["error"] == "forbidden"
    assert "evil.example" in body["detail"]
    assert "does not name this daemon" in body["detail"]


async def test_a_rebound_host_cannot_open_the_event_stream(client: Client) -> None:
    answer = await client.get("/api/v1/events", headers={"Host": "evil.example"})
    assert answer.status == 403


@pytest.mark.parametrize(
    "host", ["127.0.0.1", "localhost", "[::1]", "LOCALHOST", "127.0.0.2", "snapd.localhost"]
)
async def test_loopback_names_are_answered(client: Client, host: str) -> None:
    port = client.server.port
    assert (await client.get("/api/v1/health", headers={"Host": f"{host}:{port}"})).status == 200


async def test_the_hosts_of_allowed_origins_are_answered(
    aiohttp_client: ClientMaker, service: FakeService
) -> None:
    settings = load_settings(None, env={}, overrides={"http.allowed_origins": ["https://snap.example"]})
    client = await aiohttp_client(make_app(service, settings))
    assert (await client.get("/api/v1/health", headers={"Host": "SNAP.example"})).status == 200
    assert (await client.get("/api/v1/health", headers={"Host": "other.example"})).status == 403


async def test_off_loopback_any_host_is_answered(token_client: Client) -> None:
    # Listening elsewhere (a token is then required) the machine's names are not known here.
    assert (await token_client.get("/api/v1/health", headers={"Host": "snapd.lan:8080"})).status == 200


async def test_allowed_origins_are_accepted_and_others_are_not(
    aiohttp_client: ClientMaker, service: FakeService
) -> None:
    settings = load_settings(None, env={}, overrides={"http.allowed_origins": ["https://SNAP.example:443"]})
    client = await aiohttp_client(make_app(service, settings))
    ok = await client.post("/api/v1/rounds", json={}, headers={"Origin": "https://snap.example"})
    assert ok.status == 202
    refused = await client.post("/api/v1/rounds", json={}, headers={"Origin": "http://snap.example"})
    assert refused.status == 403


async def test_a_foreign_origin_is_403_even_with_the_token(token_client: Client) -> None:
    headers = {"Origin": "http://evil.example", "Authorization": "Bearer s3cret"}
    answer = await token_client.post("/api/v1/rounds", json={}, headers=headers)
    assert answer.status == 403
    # without an Origin (a program, not a page) the token is what counts
    assert (
        await token_client.post("/api/v1/rounds", json={}, headers={"Authorization": "Bearer s3cret"})
    ).status == 202


async def test_404_and_405_stay_so_without_a_content_type(client: Client) -> None:
    assert (await client.post("/api/v1/nope", skip_auto_headers=["Content-Type"])).status == 404
    assert (await client.post("/api/v1/positions", skip_auto_headers=["Content-Type"])).status == 405


# -- bodies within limits ----------------------------------------------------------------------


@pytest.fixture
async def roomy(aiohttp_client: ClientMaker, service: FakeService) -> Client:
    """A daemon that takes bodies of up to 4 MiB (the default is 1 MiB)."""
    settings = load_settings(None, env={}, overrides={"http.max_body_bytes": 4 << 20})
    return await aiohttp_client(make_app(service, settings))


def _deep(depth: int) -> bytes:
    return b'{"polls": ' + b"[" * depth + b"]" * depth + b"}"


@pytest.mark.parametrize(("method", "path"), BODY_WRITES)
async def test_a_body_nested_100000_deep_is_400_naming_the_limit(
    roomy: Client, method: str, path: str, caplog: pytest.LogCaptureFixture
) -> None:
    answer = await roomy.request(method, path, data=_deep(100_000), headers=JSON)
    assert answer.status == 400, await answer.text()
    body = await answer.json()
    assert body == {
        "error": "bad_request",
        "detail": f"the body nests deeper than {MAX_DEPTH} levels of arrays and objects",
    }
    assert "Traceback" not in caplog.text


async def test_a_body_at_the_depth_limit_is_parsed(roomy: Client) -> None:
    # Parsed, then refused by the model (polls is a number): a 422, not the 400 of the limit.
    answer = await roomy.post("/api/v1/rounds", data=_deep(MAX_DEPTH - 1), headers=JSON)
    assert answer.status == 422, await answer.text()
    assert (await roomy.post("/api/v1/rounds", data=_deep(MAX_DEPTH), headers=JSON)).status == 400


async def test_brackets_inside_strings_do_not_count(roomy: Client) -> None:
    data = b'{"colour": "' + b"[{" * 1000 + b'\\" ]]"}'
    answer = await roomy.post("/api/v1/rounds", data=data, headers=JSON)
    assert answer.status == 422  # an unknown field, found by the model: the body was parsed


@pytest.mark.parametrize(("method", "path"), BODY_WRITES)
async def test_a_body_of_a_million_values_is_400_naming_the_limit(
    roomy: Client, method: str, path: str
) -> None:
    wide = b"[" + b"0," * 1_000_000 + b"0]"
    answer = await roomy.request(method, path, data=io.BytesIO(wide), headers=JSON)
    assert answer.status == 400, await answer.text()
    detail = (await answer.json())["detail"]
    assert f"at most {MAX_VALUES} are read" in detail
    assert (await roomy.get("/api/v1/health")).status == 200
