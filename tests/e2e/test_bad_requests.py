"""A bad request to every endpoint of the real daemon: a 4xx with a JSON error, never a 5xx."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.proc import SIM_URL, running_daemon

pytestmark = pytest.mark.slow

JSON = "application/json"

# (method, path, query, body as raw bytes or None, content type)
BAD: list[tuple[str, str, dict[str, str], bytes | None, str]] = [
    ("GET", "/api/v1/nope", {}, None, JSON),
    ("DELETE", "/api/v1/health", {}, None, JSON),
    ("POST", "/api/v1/nodes", {}, b"{}", JSON),
    ("PUT", "/api/v1/positions", {}, b"{}", JSON),
    ("POST", "/api/v1/rounds", {}, b"{not json", JSON),
    ("POST", "/api/v1/rounds", {}, b'{"polls": 0}', JSON),
    ("POST", "/api/v1/rounds", {}, b'{"polls": "many"}', JSON),
    ("POST", "/api/v1/rounds", {}, b'{"polls": 20, "give_up": 999}', JSON),
    ("POST", "/api/v1/rounds", {}, b"[1, 2]", JSON),
    ("POST", "/api/v1/rounds", {}, b"\xff\xfe", JSON),
    ("POST", "/api/v1/rounds", {}, b"x" * 1_100_000, JSON),  # over http.max_body_bytes
    ("GET", "/api/v1/rounds/abc", {}, None, JSON),
    ("GET", "/api/v1/rounds/99999", {}, None, JSON),
    ("GET", "/api/v1/rounds/-1", {}, None, JSON),
    ("POST", "/api/v1/rounds/99999/stop", {}, b"", JSON),
    ("POST", "/api/v1/rounds/abc/stop", {}, b"", JSON),
    ("GET", "/api/v1/rounds/99999/positions", {}, None, JSON),
    ("GET", "/api/v1/measurements", {}, None, JSON),
    ("GET", "/api/v1/measurements", {"round": "abc"}, None, JSON),
    ("GET", "/api/v1/measurements", {"round": "99999"}, None, JSON),
    ("GET", "/api/v1/measurements", {"round": "1", "after": "zzz"}, None, JSON),
    ("GET", "/api/v1/measurements", {"round": "1", "limit": "-5"}, None, JSON),
    ("GET", "/api/v1/query/nearest", {}, None, JSON),
    ("GET", "/api/v1/query/nearest", {"x": "nan", "y": "1"}, None, JSON),
    ("GET", "/api/v1/query/within", {"x": "1", "y": "1", "r": "-2"}, None, JSON),
    ("GET", "/api/v1/query/region", {"xmin": "0", "ymin": "0", "xmax": "wide", "ymax": "1"}, None, JSON),
    ("GET", "/api/v1/query/distance", {"a": "1", "b": "999"}, None, JSON),
    ("GET", "/api/v1/query/distance", {"a": "one"}, None, JSON),
    ("PUT", "/api/v1/calibration", {}, b'{"a": "steep"}', JSON),
    ("PUT", "/api/v1/calibration", {}, b'{"unit": "dbm", "a": 0, "b": 1, "c": -40, "sigma_db": 3}', JSON),
    ("PUT", "/api/v1/calibration", {}, b'{"unit": "volts", "a": -20, "b": 1, "c": -40, "sigma_db": 3}', JSON),
    ("PUT", "/api/v1/anchors", {}, b'[{"id": "x", "x": 0, "y": 0}]', JSON),
    (
        "PUT",
        "/api/v1/anchors",
        {},
        b'{"anchors": [{"id": 1, "x": 0, "y": 0}, {"id": 1, "x": 1, "y": 1}]}',
        JSON,
    ),
    ("PUT", "/api/v1/anchors", {}, b"null", JSON),
    ("POST", "/api/v1/events", {}, b"", JSON),
    ("POST", "/metrics", {}, b"", JSON),
    ("PUT", "/openapi.json", {}, b"", JSON),
    ("POST", "/api/v1/rounds", {}, b'{"polls": 20}', "text/plain"),
    ("POST", "/api/v1/rounds", {}, b"", "text/plain"),  # what a cross-site form can send
    ("POST", "/api/v1/rounds/1/stop", {}, b"", "application/x-www-form-urlencoded"),
    ("POST", "/api/v1/rounds", {}, b'{"polls": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", JSON),
    ("PUT", "/api/v1/calibration", {}, b'{"nodes": ' + b'{"1": ' * 50_000 + b"0" + b"}" * 50_001, JSON),
    ("PUT", "/api/v1/anchors", {}, b"[" + b"0," * 450_000 + b"0]", JSON),  # 900 kB of values
    # nonsense that used to be stored: RSSI rising with distance in dBm, three anchors at one spot
    ("PUT", "/api/v1/calibration", {}, b'{"unit": "dbm", "a": 5}', JSON),
    (
        "PUT",
        "/api/v1/anchors",
        {},
        b'[{"id": 1, "x": 0, "y": 0}, {"id": 2, "x": 0, "y": 0}, {"id": 3, "x": 0, "y": 0}]',
        JSON,
    ),
    ("PUT", "/api/v1/anchors", {}, b'[{"id": 1, "x": 0, "y": 0}, {"id": 2, "x": 5, "y": 0}]', JSON),
    ("GET", "/api/v1/query/region", {"xmin": "5", "ymin": "0", "xmax": "0", "ymax": "1"}, None, JSON),
]


async def test_every_endpoint_answers_a_bad_request_with_a_json_4xx(tmp_path: Path) -> None:
    async with running_daemon(tmp_path, "--serial", SIM_URL) as daemon:
        await daemon.wait_for("/api/v1/health", lambda h: h["link"] == "up")
        failures: list[str] = []
        for method, path, query, body, content_type in BAD:
            headers = {"Content-Type": content_type} if body is not None else {}
            data = io.BytesIO(body) if body is not None else None
            async with daemon.session.request(
                method, daemon.base + path, params=query or None, data=data, headers=headers
            ) as resp:
                text = await resp.text()
                parsed: Any = None
                if resp.content_type == JSON:
                    parsed = await resp.json()
                ok = 400 <= resp.status < 500 and isinstance(parsed, dict) and "error" in parsed
                if not ok:
                    failures.append(f"{method} {path} {query} -> {resp.status} {text[:200]!r}")
        assert not failures, "\n".join(failures)
        # and the daemon is still well after all of it
        status, health = await daemon.get("/api/v1/health")
        assert status == 200
        assert health["status"] == "ok"
        # none of it started a round or changed the calibration or anchors, and nothing reached
        # the log as a bug
        assert (await daemon.get("/api/v1/rounds"))[1]["total"] == 0
        assert (await daemon.get("/api/v1/anchors"))[1] == []
        assert (await daemon.get("/api/v1/calibration"))[1]["unit"] == "adc"  # the scenario's
        assert "Traceback" not in daemon.log()
