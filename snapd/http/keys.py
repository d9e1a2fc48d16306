"""The typed application keys the HTTP layer's parts share."""

from __future__ import annotations

import asyncio
from collections import Counter
from dataclasses import dataclass, field

from aiohttp import web

from snapd.config import Settings
from snapd.service import Service


@dataclass
class HttpStats:
    """Counters for /metrics: answers by status, bugs caught by the catch-all, open streams."""

    responses: Counter[int] = field(default_factory=Counter)
    internal_errors: int = 0
    event_streams: int = 0


SERVICE_KEY = web.AppKey("service", Service)
SETTINGS_KEY = web.AppKey("settings", Settings)
STATS_KEY = web.AppKey("http_stats", HttpStats)
# Set on shutdown: open event streams end so that the server can close.
CLOSING_KEY = web.AppKey("closing", asyncio.Event)
