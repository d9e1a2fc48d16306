"""The typed application keys the HTTP layer's parts share."""

from __future__ import annotations

import asyncio
from collections import Counter
from dataclasses import dataclass, field

from aiohttp import web

from snapd.config import Settings
from snapd.domain import Positions
from snapd.formats import positions_to_json
from snapd.http.service import Service


@dataclass
class HttpStats:
    """Counters for /metrics: answers by status, bugs caught by the catch-all (open event
    streams are the event hub's subscribers, counted there)."""

    responses: Counter[int] = field(default_factory=Counter)
    internal_errors: int = 0


class PositionsCache:
    """The JSON of the last Positions served. ``Positions`` is frozen all the way down (tuples of
    frozen dataclasses), so the same object always serializes to the same bytes; the cache holds
    the object itself, so its identity cannot be reused by another."""

    def __init__(self) -> None:
        self._value: Positions | None = None
        self._json = b""

    def json(self, value: Positions) -> bytes:
        if value is not self._value:
            self._json = positions_to_json(value).encode()
            self._value = value
        return self._json


SERVICE_KEY = web.AppKey("service", Service)
POSITIONS_CACHE_KEY = web.AppKey("positions_cache", PositionsCache)
SETTINGS_KEY = web.AppKey("settings", Settings)
STATS_KEY = web.AppKey("http_stats", HttpStats)
# Set on shutdown: open event streams end so that the server can close.
CLOSING_KEY = web.AppKey("closing", asyncio.Event)
OWN_ORIGINS_KEY = web.AppKey("own_origins", dict[int, frozenset[str]])
"""The daemon's own origins by the local port a request came in on (``middleware``)."""
OWN_HOSTS_KEY = web.AppKey("own_hosts", frozenset[str])
"""Listening on loopback, the names a request's ``Host`` may give besides a loopback address
(``origins.own_hosts``); empty off loopback, where any ``Host`` is answered (``middleware``)."""
