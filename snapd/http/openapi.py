"""The OpenAPI 3.1 document, generated from the endpoint table and its pydantic models.

Every model's JSON schema goes into ``components/schemas`` (pydantic's ``$defs`` are hoisted
there by ``ref_template``); operations refer to them. Nothing is written by hand but the
summaries and the few non-JSON endpoints (events, metrics, the page, this document).
Enumerations are named components too (``schema_base``). An operation's id is its handler's
name, verb first (``get_``, ``list_``, ``start_``, ``stop_``, ``put_``, ``query_``, ``stream_``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel
from pydantic.json_schema import JsonSchemaMode, models_json_schema

from snapd import __version__
from snapd.http import schemas as s
from snapd.http.routes import Endpoint

REF = "#/components/schemas/{model}"
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})

_ERRORS = {
    400: "the body is not JSON, or nests deeper or holds more values than the API reads",
    401: "a token is configured and this request changes state: send Authorization: Bearer TOKEN",
    403: "another web page sent this request (its Origin is not the daemon's own nor in http.allowed_origins)",
    404: "no such resource",
    405: "method not allowed",
    409: "conflicts with the daemon's state",
    413: "the body is larger than http.max_body_bytes",
    415: "no Content-Type: application/json (needed on every POST and PUT, an empty body too)",
    422: "values that do not validate",
    500: "a bug in snapd (never expected)",
    503: "the daemon cannot serve this now (e.g. its disk is full); detail says why",
}

# (method, path, operationId, summary, media type, description) of the endpoints that are not JSON.
_OTHER: tuple[tuple[str, str, str, str, str, str], ...] = (
    (
        "GET",
        "/api/v1/events",
        "stream_events",
        "Server-sent events",
        "text/event-stream",
        "Events `round` (RoundOut), `positions` (PositionsOut), `node` (NodeOut) and `link` (LinkOut);"
        " each `data` line is that model as JSON, each `id` line `<boot>-<n>` (n increases; boot is"
        " new in every daemon process). A client reconnecting with `Last-Event-ID` (or"
        " `?last_event_id=`) gets the events it missed from a bounded replay buffer, or one `reset`"
        " event (ResetOut) when they cannot be replayed: re-fetch the state, then go on. The stream"
        " starts with a `retry:` hint and a comment line naming the id it starts after; idle streams"
        " get a comment line as a heartbeat. Neither is an event: every event has data.",
    ),
    (
        "GET",
        "/metrics",
        "get_metrics",
        "Prometheus metrics",
        "text/plain",
        "Prometheus' text format 0.0.4, or OpenMetrics 1.0.0 when the Accept header prefers"
        " application/openmetrics-text (docs/metrics.md lists every metric).",
    ),
    ("GET", "/openapi.json", "get_openapi", "This document", "application/json", "OpenAPI 3.1."),
    ("GET", "/", "get_page", "The live map page", "text/html", "The map of the sensors' positions."),
)


# Parameters of the endpoints that are not JSON, by path.
_OTHER_PARAMETERS: dict[str, list[dict[str, Any]]] = {
    "/api/v1/events": [
        {
            "name": "Last-Event-ID",
            "in": "header",
            "required": False,
            "description": "the id of the last event received: the stream resumes after it",
            "schema": {"type": "string"},
        },
        {
            "name": "last_event_id",
            "in": "query",
            "required": False,
            "description": "the same, for clients that cannot set headers (the header wins)",
            "schema": {"type": "string"},
        },
    ]
}

_SECURITY = {
    "bearer": {
        "type": "http",
        "scheme": "bearer",
        "description": "http.api_token: needed by every request that changes state",
    }
}


def _ref(name: str) -> dict[str, str]:
    return {"$ref": REF.format(model=name)}


def _schemas(endpoints: Sequence[Endpoint]) -> tuple[dict[str, Any], dict[tuple[object, str], Any]]:
    wanted: list[tuple[type[BaseModel], JsonSchemaMode]] = [(s.ErrorOut, "serialization")]
    for extra in (s.RoundOut, s.PositionsOut, s.NodeOut, s.LinkOut, s.ResetOut):
        wanted.append((extra, "serialization"))
    for ep in endpoints:
        if ep.response is not None:
            wanted.append((ep.response, "serialization"))
        if ep.body is not None:
            wanted.append((ep.body, "validation"))
    unique = list(dict.fromkeys(wanted))
    refs, definitions = models_json_schema(unique, ref_template=REF)
    table: dict[tuple[object, str], Any] = {}
    for key, schema in refs.items():
        table[key] = schema
    return definitions.get("$defs", {}), table


def _parameters(ep: Endpoint) -> list[dict[str, Any]]:
    params: list[dict[str, Any]] = []
    for name in re.findall(r"\{(\w+)\}", ep.path):
        params.append(
            {"name": name, "in": "path", "required": True, "schema": {"type": "integer", "minimum": 1}}
        )
    if ep.query is not None:
        schema = ep.query.model_json_schema(ref_template=REF)
        required = set(schema.get("required", ()))
        for name, prop in schema.get("properties", {}).items():
            param: dict[str, Any] = {
                "name": name,
                "in": "query",
                "required": name in required,
                "schema": prop,
            }
            if "description" in prop:
                param["description"] = prop["description"]
            params.append(param)
    return params


def _error_statuses(ep: Endpoint, token_required: bool) -> list[int]:
    statuses = set(ep.errors) | {503}
    if ep.body is not None:
        statuses |= {400, 413, 415, 422}
    if ep.query is not None:
        statuses.add(422)
    if ep.method in STATE_CHANGING:
        statuses.add(403)
    if ep.method in ("POST", "PUT"):
        statuses.add(415)
    if token_required and ep.method in STATE_CHANGING:
        statuses.add(401)
    return sorted(statuses)


def build(endpoints: Sequence[Endpoint], *, token_required: bool) -> dict[str, Any]:
    """The whole document as JSON-ready values. ``token_required`` (http.api_token is set): the
    state-changing operations carry the bearer scheme and a 401; without a token they need none,
    and the document says so rather than promise a check that is not made."""
    components, refs = _schemas(endpoints)
    paths: dict[str, dict[str, Any]] = {}
    for ep in endpoints:
        op: dict[str, Any] = {
            "summary": ep.summary,
            "operationId": ep.handler.__name__,
            "responses": {},
        }
        params = _parameters(ep)
        if params:
            op["parameters"] = params
        if ep.body is not None:
            op["requestBody"] = {
                "required": ep.body is not s.RoundIn and ep.body is not s.EmptyIn,
                "content": {"application/json": {"schema": refs[(ep.body, "validation")]}},
            }
        ok: dict[str, Any] = {"description": ep.summary}
        if ep.response is not None:
            ok["content"] = {ep.media_type: {"schema": refs[(ep.response, "serialization")]}}
        op["responses"][str(ep.status)] = ok
        for status in _error_statuses(ep, token_required):
            op["responses"][str(status)] = {
                "description": _ERRORS.get(status, "error"),
                "content": {"application/json": {"schema": _ref("ErrorOut")}},
            }
        if token_required and ep.method in STATE_CHANGING:
            op["security"] = [{"bearer": []}]
        paths.setdefault(ep.path, {})[ep.method.lower()] = op
    for method, path, operation, summary, media, description in _OTHER:
        other: dict[str, Any] = {
            "summary": summary,
            "description": description,
            "operationId": operation,
            "responses": {
                "200": {"description": summary, "content": {media: {"schema": {"type": "string"}}}}
            },
        }
        if path in _OTHER_PARAMETERS:
            other["parameters"] = _OTHER_PARAMETERS[path]
        paths.setdefault(path, {})[method.lower()] = other
    return {
        "openapi": "3.1.0",
        "info": {
            "title": "snapd",
            "version": __version__,
            "description": "Sensor network access point: positions of a wireless sensor network from RSSI.",
        },
        "paths": paths,
        "components": {"schemas": components, **({"securitySchemes": _SECURITY} if token_required else {})},
    }
