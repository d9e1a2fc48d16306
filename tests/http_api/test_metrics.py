"""/metrics: Prometheus text exposition of the service's metrics and the HTTP layer's own."""

from __future__ import annotations

from snapd.domain import Metric
from snapd.http.metrics import CONTENT_TYPE, parse, render
from tests.http_api.conftest import Client


def test_render_groups_by_name_and_escapes_labels() -> None:
    text = render(
        [
            Metric("rounds_total", 2, "counter", "rounds by state", {"state": "complete"}),
            Metric("rounds_total", 1, "counter", "rounds by state", {"state": 'odd "one"\n'}),
            Metric("estimator-update seconds", 0.125),
            Metric("up", float("inf")),
        ]
    )
    assert text.splitlines() == [
        "# HELP snapd_rounds_total rounds by state",
        "# TYPE snapd_rounds_total counter",
        'snapd_rounds_total{state="complete"} 2',
        'snapd_rounds_total{state="odd \\"one\\"\\n"} 1',
        "# TYPE snapd_estimator_update_seconds gauge",
        "snapd_estimator_update_seconds 0.125",
        "# TYPE snapd_up gauge",
        "snapd_up +Inf",
    ]


async def test_metrics_endpoint(client: Client) -> None:
    await client.get("/api/v1/health")
    await client.get("/api/v1/nope")
    answer = await client.get("/metrics")
    assert answer.headers["Content-Type"] == CONTENT_TYPE
    samples = parse(await answer.text())
    assert samples[("snapd_link_frames_in_total", ())] == 42
    assert samples[("snapd_rounds_total", (("state", "all"),))] == 0
    assert samples[("snapd_http_responses_total", (("code", "200"),))] == 1
    assert samples[("snapd_http_responses_total", (("code", "404"),))] == 1
    assert samples[("snapd_http_event_streams", ())] == 0
