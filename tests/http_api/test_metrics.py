"""/metrics: the prometheus_client registry of the service's collector and the HTTP layer's own."""

from __future__ import annotations

from prometheus_client.parser import text_string_to_metric_families

from tests.http_api.conftest import Client
from tests.promtool import check_metrics


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


async def test_metrics_endpoint(client: Client) -> None:
    await client.get("/api/v1/health")
    await client.get("/api/v1/nope")
    answer = await client.get("/metrics")
    assert answer.headers["Content-Type"] == "text/plain; version=0.0.4; charset=utf-8"
    text = await answer.text()
    samples = _samples(text)
    assert samples[("snapd_link_frames_received_total", ())] == 42
    assert samples[("snapd_http_responses_total", (("code", "200"),))] == 1
    assert samples[("snapd_http_responses_total", (("code", "404"),))] == 1
    assert samples[("snapd_http_internal_errors_total", ())] == 0
    assert samples[("snapd_estimator_update_duration_seconds_bucket", (("le", "+Inf"),))] == 2
    assert samples[("snapd_estimator_update_duration_seconds_sum", ())] == 0.25
    # The library's own collectors: the process, the interpreter, its garbage collector.
    assert ("process_start_time_seconds", ()) in samples
    assert any(name == "python_info" for name, _ in samples)
    assert "# HELP snapd_http_responses_total HTTP answers sent, by status code." in text.splitlines()
    result = check_metrics(await (await client.get("/metrics")).read())
    assert result.returncode == 0, result.stdout + result.stderr


async def test_a_scraper_that_prefers_openmetrics_gets_it(client: Client) -> None:
    accept = "application/openmetrics-text;version=1.0.0,text/plain;version=0.0.4;q=0.5,*/*;q=0.1"
    answer = await client.get("/metrics", headers={"Accept": accept})
    assert answer.headers["Content-Type"].startswith("application/openmetrics-text; version=1.0.0")
    text = await answer.text()
    assert text.endswith("# EOF\n")
    assert "snapd_link_frames_received_total 42.0" in text.splitlines()
