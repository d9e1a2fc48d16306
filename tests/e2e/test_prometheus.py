"""/metrics of the real daemon, checked by Prometheus' own ``promtool`` during a round, and the
sample alerting rules of docs/ checked by it too (and against what the daemon exposes)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from prometheus_client.parser import text_string_to_metric_families

from snapd import __version__
from tests.e2e.proc import REPO, SIM_URL, Daemon, running_daemon
from tests.promtool import check_metrics, check_rules

pytestmark = pytest.mark.slow

RULES = REPO / "docs" / "prometheus-alerts.yml"
TABLE = REPO / "docs" / "metrics.md"


async def _scrape(daemon: Daemon) -> bytes:
    async with daemon.session.get(daemon.base + "/metrics") as resp:
        assert resp.status == 200
        assert resp.headers["Content-Type"] == "text/plain; version=0.0.4; charset=utf-8"
        return await resp.read()


def _values(scrape: bytes) -> dict[str, dict[tuple[tuple[str, str], ...], float]]:
    out: dict[str, dict[tuple[tuple[str, str], ...], float]] = {}
    for family in text_string_to_metric_families(scrape.decode()):
        for sample in family.samples:
            out.setdefault(sample.name, {})[tuple(sorted(sample.labels.items()))] = sample.value
    return out


async def test_a_scrape_during_a_round_passes_promtool(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        status, started = await daemon.post("/api/v1/rounds", {"polls": 20})
        assert status == 202, started
        await daemon.wait_for(f"/api/v1/rounds/{started['id']}", lambda r: r["progress"]["samples"] > 0)
        during = await _scrape(daemon)
        ended: dict[str, Any] = await daemon.wait_for(
            f"/api/v1/rounds/{started['id']}", lambda r: r["state"] != "running", 90
        )
        after = await _scrape(daemon)
    for scrape in (during, after):
        result = check_metrics(scrape)
        assert result.returncode == 0, result.stdout + result.stderr + scrape.decode()
    now = _values(during)
    assert now["snapd_link_up"][()] == 1
    assert now["snapd_round_running"][()] == 1
    assert now["snapd_samples_total"][()] > 0
    assert now["snapd_link_received_bytes_total"][()] > 0
    assert now["snapd_build_info"][(("version", __version__),)] == 1
    then = _values(after)
    assert ended["state"] == "complete", ended
    assert then["snapd_rounds_ended_total"][(("state", "complete"),)] == 1
    assert then["snapd_estimator_solve_duration_seconds_count"][()] == 1
    assert then["snapd_estimator_update_duration_seconds_count"][()] > 0
    buckets = then["snapd_estimator_solve_duration_seconds_bucket"]
    assert buckets[(("le", "+Inf"),)] == 1
    # No metric is named twice in two ways (the old link_link_downs, event_subscribers beside
    # http_event_streams) and no HELP text is a class path.
    text = after.decode()
    assert "link_link" not in text
    assert not re.search(r"^# HELP \S+ .*snapd\.\w+\.", text, re.MULTILINE)
    assert "snapd_http_event_streams" not in text
    # docs/metrics.md lists exactly the families exposed.
    families = {
        f.name + ("_total" if f.type == "counter" else "")
        for f in text_string_to_metric_families(text)
        if f.name.startswith("snapd_")
    }
    documented = set(re.findall(r"^\| `(snapd_\w+)`", TABLE.read_text(), re.MULTILINE))
    # (The SerialForwarder's appear only with serial.sf_listen: tests/e2e/test_serialforwarder.py.)
    only_with_forwarder = {name for name in documented if name.startswith("snapd_forwarder_")}
    assert documented - only_with_forwarder == families, (
        sorted(documented - families),
        sorted(families - documented),
    )
    assert only_with_forwarder


async def test_the_sample_alerting_rules_pass_promtool_and_name_real_metrics(tmp_path: Path) -> None:
    result = check_rules(RULES)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "SUCCESS: 7 rules found" in result.stdout
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/nodes", lambda body: len(body["nodes"]) == 5)
        exposed = set(_values(await _scrape(daemon)))
    named = set(re.findall(r"\bsnapd_[a-z_]+", RULES.read_text()))
    assert named, "the rules name no snapd metric"
    # A histogram's series appear once it has a family; counters by label once counted: compare
    # by family name (the exposition writes every family, even with no sample yet counted).
    assert named - exposed == set(), sorted(exposed)
