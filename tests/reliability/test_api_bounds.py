"""Regression: a round number past SQLite's 64-bit integers in a query string was a 500 (an
OverflowError in the store) on the real daemon; found by schemathesis against /openapi.json.
It is a 422 naming the parameter now, before any store is asked."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

import pytest
from aiohttp import web
from aiohttp.test_utils import TestClient

from snapd.config import load_settings
from snapd.http import make_app
from tests.http_api.fake_service import FakeService

Client = TestClient[web.Request, web.Application]

HUGE = str(2**65)


@pytest.mark.parametrize(
    "path",
    [
        f"/api/v1/measurements?round={HUGE}",
        f"/api/v1/query/nearest?x=1&y=1&round={HUGE}",
        f"/api/v1/query/within?x=1&y=1&r=2&round={HUGE}",
        f"/api/v1/query/region?xmin=0&ymin=0&xmax=1&ymax=1&round={HUGE}",
        f"/api/v1/query/distance?a=1&b=2&round={HUGE}",
    ],
)
async def test_a_round_number_beyond_64_bits_is_a_422(
    aiohttp_client: Callable[[web.Application], Awaitable[Client]], path: str
) -> None:
    client = await aiohttp_client(make_app(FakeService(), load_settings(None, env={})))
    resp = await client.get(path)
    assert resp.status == 422, await resp.text()
    body = await resp.json()
    assert "round" in str(body["detail"])
