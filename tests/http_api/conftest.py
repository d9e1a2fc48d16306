"""Fixtures: the real app on a FakeService, through pytest-aiohttp's test client."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

import pytest
from aiohttp import web
from aiohttp.test_utils import TestClient

from snapd.config import Settings, load_settings
from snapd.http import make_app
from tests.http_api.fake_service import FakeService

Client = TestClient[web.Request, web.Application]
ClientMaker = Callable[[web.Application], Awaitable[Client]]


@pytest.fixture
def service() -> FakeService:
    return FakeService()


@pytest.fixture
def settings() -> Settings:
    return load_settings(None, env={}, overrides={"http.max_body_bytes": 4096})


@pytest.fixture
async def client(aiohttp_client: ClientMaker, service: FakeService, settings: Settings) -> Client:
    return await aiohttp_client(make_app(service, settings))


@pytest.fixture
async def token_client(aiohttp_client: ClientMaker, service: FakeService) -> Client:
    secured = load_settings(
        None, env={}, overrides={"http.api_token": "s3cret", "http.listen": "0.0.0.0:8080"}
    )
    return await aiohttp_client(make_app(service, secured))
