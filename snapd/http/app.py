"""``make_app(service, settings)``: the aiohttp application of the HTTP API and the map page."""

from __future__ import annotations

import asyncio
import json
from importlib import resources
from pathlib import Path

from aiohttp import web

from snapd.config import Settings, is_loopback
from snapd.errors import ConfigError
from snapd.http import metrics, openapi
from snapd.http.events import ENCODED_KEY, EncodedEvents, events
from snapd.http.keys import (
    CLOSING_KEY,
    OWN_HOSTS_KEY,
    OWN_ORIGINS_KEY,
    POSITIONS_CACHE_KEY,
    SERVICE_KEY,
    SETTINGS_KEY,
    STATS_KEY,
    HttpStats,
    PositionsCache,
)
from snapd.http.middleware import auth_middleware, error_middleware
from snapd.http.origins import own_hosts
from snapd.http.routes import ENDPOINTS
from snapd.http.service import Service

STATIC_DIR = Path(str(resources.files("snapd.http").joinpath("static")))
OPENAPI_KEY = web.AppKey("openapi", bytes)

_PLACEHOLDER = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>snapd</title></head>
<body><h1>snapd</h1><p>The map page is not installed. The API is at
<a href="api/v1/positions">api/v1/positions</a>; its description at
<a href="openapi.json">openapi.json</a>.</p></body></html>
"""


async def page(request: web.Request) -> web.Response:
    index = STATIC_DIR / "index.html"
    if index.is_file():
        return web.Response(body=index.read_bytes(), content_type="text/html", charset="utf-8")
    return web.Response(text=_PLACEHOLDER, content_type="text/html")


async def _revalidate_page_files(request: web.Request, response: web.StreamResponse) -> None:
    """The page and its modules are revalidated on every load (a 304 when unchanged), so that a
    browser never runs old and new modules of the page together after an upgrade."""
    if request.path == "/" or request.path.startswith("/static/"):
        response.headers["Cache-Control"] = "no-cache"


async def openapi_json(request: web.Request) -> web.Response:
    return web.Response(body=request.app[OPENAPI_KEY], content_type="application/json")


async def _end_streams(app: web.Application) -> None:
    app[CLOSING_KEY].set()


def make_app(service: Service, settings: Settings) -> web.Application:
    """The application; ConfigError if it would listen off loopback without a token."""
    http = settings.http
    if not http.api_token and not is_loopback(http.host):
        raise ConfigError(
            f"http.listen: {http.host} is not a loopback address: set http.api_token to listen there"
        )
    app = web.Application(
        client_max_size=http.max_body_bytes, middlewares=[error_middleware, auth_middleware]
    )
    app[SERVICE_KEY] = service
    app[SETTINGS_KEY] = settings
    app[STATS_KEY] = HttpStats()
    app[OWN_ORIGINS_KEY] = {}
    app[OWN_HOSTS_KEY] = own_hosts(http.allowed_origins) if is_loopback(http.host) else frozenset()
    app[CLOSING_KEY] = asyncio.Event()
    app[POSITIONS_CACHE_KEY] = PositionsCache()
    app[ENCODED_KEY] = EncodedEvents()
    app[OPENAPI_KEY] = json.dumps(
        openapi.build(ENDPOINTS, token_required=bool(http.api_token)), separators=(",", ":")
    ).encode()
    for endpoint in ENDPOINTS:
        app.router.add_route(endpoint.method, endpoint.path, endpoint.handler, name=endpoint.handler.__name__)
    app.router.add_get("/api/v1/events", events, name="events")
    app.router.add_get(
        "/metrics",
        metrics.handler(metrics.make_registry(service.collector(), app[STATS_KEY])),
        name="metrics",
    )
    app.router.add_get("/openapi.json", openapi_json, name="openapi")
    app.router.add_get("/", page, name="page")
    if STATIC_DIR.is_dir():
        app.router.add_static("/static/", STATIC_DIR, name="static")
    app.on_response_prepare.append(_revalidate_page_files)
    app.on_shutdown.append(_end_streams)
    return app
