"""``GET /metrics`` through the official prometheus_client: its registry, collectors and exposition.

The application's registry holds the service's collector (the daemon's counters,
``snapd.daemon.metrics``), the HTTP layer's own (answers by status, bugs caught) and the
library's process, platform and garbage-collector collectors. The library's aiohttp handler
serves it in the format the scraper asks for (``Accept``): the text format 0.0.4 by default,
OpenMetrics for a Prometheus that prefers it.
"""

from __future__ import annotations

from collections.abc import Iterator

from aiohttp.typedefs import Handler
from prometheus_client import GCCollector, PlatformCollector, ProcessCollector
from prometheus_client.aiohttp import make_aiohttp_handler
from prometheus_client.core import CounterMetricFamily, Metric
from prometheus_client.registry import Collector, CollectorRegistry

from snapd.http.keys import HttpStats

PREFIX = "snapd_"


class HttpCollector:
    """The HTTP layer's counters: answers by status code, and bugs the catch-all turned into 500s."""

    def __init__(self, stats: HttpStats) -> None:
        self._stats = stats

    def collect(self) -> Iterator[Metric]:
        responses = CounterMetricFamily(
            PREFIX + "http_responses", "HTTP answers sent, by status code.", labels=["code"]
        )
        for code, count in sorted(self._stats.responses.items()):
            responses.add_metric([str(code)], count)
        yield responses
        yield CounterMetricFamily(
            PREFIX + "http_internal_errors",
            "Requests that met a bug in snapd (answered 500 by the catch-all; the log has the traceback).",
            value=self._stats.internal_errors,
        )


def make_registry(service: Collector, stats: HttpStats) -> CollectorRegistry:
    """The registry that /metrics serves (one per application, so tests do not share one)."""
    registry = CollectorRegistry(auto_describe=False)
    registry.register(service)
    registry.register(HttpCollector(stats))
    ProcessCollector(registry=registry)
    PlatformCollector(registry=registry)
    GCCollector(registry=registry)
    return registry


def handler(registry: CollectorRegistry) -> Handler:
    """The library's aiohttp handler (content negotiation, gzip when the client asks)."""
    return make_aiohttp_handler(registry)
