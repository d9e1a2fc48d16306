"""/openapi.json: a valid OpenAPI 3.1 document, generated from the models, that real answers match."""

from __future__ import annotations

from typing import Any

import jsonschema
from openapi_spec_validator import validate

from snapd.http.routes import ENDPOINTS
from snapd.http.schemas import RoundIn
from tests.http_api.conftest import Client
from tests.http_api.fake_service import FakeService


def _schema_of(doc: dict[str, Any], path: str, method: str, status: str) -> dict[str, Any]:
    content = doc["paths"][path][method]["responses"][status]["content"]["application/json"]
    # Resolve #/components/... refs against the whole document.
    return {**content["schema"], "components": doc["components"]}


async def test_the_document_is_valid_and_covers_every_route(client: Client) -> None:
    doc = await (await client.get("/openapi.json")).json()
    validate(doc)
    for ep in ENDPOINTS:
        assert ep.method.lower() in doc["paths"][ep.path], ep.path
    for path in ("/api/v1/events", "/metrics", "/", "/openapi.json"):
        assert "get" in doc["paths"][path]
    # Without a token nothing needs one, and the document promises no check it does not make.
    assert "security" not in doc["paths"]["/api/v1/rounds"]["post"]
    assert "401" not in doc["paths"]["/api/v1/rounds"]["post"]["responses"]


async def test_with_a_token_the_state_changing_operations_say_so(token_client: Client) -> None:
    doc = await (await token_client.get("/openapi.json")).json()
    validate(doc)
    post = doc["paths"]["/api/v1/rounds"]["post"]
    assert post["security"] == [{"bearer": []}]
    assert "401" in post["responses"]
    assert "security" not in doc["paths"]["/api/v1/rounds"]["get"]
    assert doc["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"


async def test_schemas_come_from_the_models(client: Client) -> None:
    doc = await (await client.get("/openapi.json")).json()
    polls = doc["components"]["schemas"]["RoundIn"]["properties"]["polls"]
    assert polls == RoundIn.model_json_schema()["properties"]["polls"]
    params = {p["name"]: p for p in doc["paths"]["/api/v1/query/within"]["get"]["parameters"]}
    assert set(params) == {"x", "y", "r", "round"}
    assert [name for name, p in params.items() if not p["required"]] == ["round"]


async def test_real_answers_match_the_document(client: Client, service: FakeService) -> None:
    doc = await (await client.get("/openapi.json")).json()
    await client.post("/api/v1/rounds", json={"polls": 3})
    service.finish(1, [])
    checks = [
        ("/api/v1/health", "get", "200"),
        ("/api/v1/nodes", "get", "200"),
        ("/api/v1/positions", "get", "200"),
        ("/api/v1/rounds", "get", "200"),
        ("/api/v1/rounds/{id}", "get", "200"),
        ("/api/v1/rounds/{id}/positions", "get", "200"),
        ("/api/v1/measurements?round=1", "get", "200"),
        ("/api/v1/query/nearest?x=0&y=0", "get", "200"),
        ("/api/v1/query/within?x=0&y=0&r=5", "get", "200"),
        ("/api/v1/query/region?xmin=0&ymin=0&xmax=5&ymax=5", "get", "200"),
        ("/api/v1/query/distance?a=1&b=3", "get", "200"),
        ("/api/v1/calibration", "get", "200"),
        ("/api/v1/anchors", "get", "200"),
        ("/api/v1/rounds/{id}", "get", "404"),
    ]
    for url, method, status in checks:
        concrete = url.replace("{id}", "1" if status == "200" else "77")
        answer = await client.get(concrete)
        assert str(answer.status) == status, concrete
        jsonschema.validate(await answer.json(), _schema_of(doc, url.split("?")[0], method, status))


def _keys(node: Any) -> set[str]:
    if isinstance(node, dict):
        return set(node) | {k for v in node.values() for k in _keys(v)}
    if isinstance(node, list):
        return {k for v in node for k in _keys(v)}
    return set()


async def test_every_bound_is_json_schema(client: Client) -> None:
    """pydantic writes raw ge/le when it cannot map a bound: a client would ignore them."""
    doc = await (await client.get("/openapi.json")).json()
    assert _keys(doc) & {"ge", "le", "gt", "lt"} == set()
