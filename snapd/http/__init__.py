"""The HTTP API and the map page: ``make_app(service, settings) -> aiohttp.web.Application``."""

from snapd.http.app import make_app

__all__ = ["make_app"]
