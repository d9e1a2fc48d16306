"""The JSON API's handlers and the table of endpoints that routing and OpenAPI both read.

A handler parses its input with a pydantic model (``read_body``, ``read_query``), calls the
``Service``, and answers with a pydantic model. Bad input raises ``ApiError`` (400 for a body
that is not JSON, 422 for values that do not validate, 404 for an unknown id); the service's
own errors are mapped by ``error_middleware``.
"""

from __future__ import annotations

import re
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

from aiohttp import web
from pydantic import BaseModel, ValidationError

from snapd.domain import Anchor, Positions, RoundRequest
from snapd.errors import InputFileError
from snapd.formats import anchor_problem, calibration_from_dict, positions_to_json
from snapd.http import bodies, query
from snapd.http import schemas as s
from snapd.http.keys import POSITIONS_CACHE_KEY, SERVICE_KEY
from snapd.http.middleware import ApiError, validation_detail

M = TypeVar("M", bound=BaseModel)
Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]

_ROUND_ID = re.compile(r"[0-9]{1,12}")


def json_ok(model: BaseModel, status: int = 200) -> web.Response:
    # Bytes, not str: aiohttp writes a bytes body directly, a str one through its payload layer.
    return json_bytes(model.model_dump_json().encode(), status)


def json_bytes(body: bytes, status: int = 200) -> web.Response:
    return web.Response(status=status, body=body, content_type="application/json")


async def read_body(request: web.Request, model: type[M], *, empty_is: str | None = None) -> M:
    """The JSON body as ``model``; ``empty_is`` is the JSON used for an empty body (else 422)."""
    # aiohttp raises 413 past client_max_size; the middleware has checked the content type.
    raw = await request.read()
    if not raw.strip():
        if empty_is is None:
            raise ApiError(422, [{"field": "(body)", "problem": "a JSON body is required"}])
        raw = empty_is.encode()
    try:
        data = bodies.parse_json(raw)
    except bodies.BodyLimit as err:
        raise ApiError(400, str(err)) from None
    except ValueError as err:  # not UTF-8, not JSON
        raise ApiError(400, f"the body is not valid JSON: {err}") from None
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ApiError(422, validation_detail(err)) from None


def read_query(request: web.Request, model: type[M]) -> M:
    """The query string as ``model``. A parameter of the model given twice is a 422 (which one
    was meant? ``?round=1&round=2`` must not answer on one of them); unknown ones are ignored."""
    twice = [
        {"field": key, "problem": f"given {n} times ({', '.join(map(repr, values))}): give it once"}
        for key in dict.fromkeys(request.query)
        if key in model.model_fields and (n := len(values := request.query.getall(key))) > 1
    ]
    if twice:
        raise ApiError(422, twice)
    data = {key: request.query.getall(key)[-1] for key in request.query}
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ApiError(422, validation_detail(err)) from None


def round_id(request: web.Request) -> int:
    text = request.match_info["id"]
    if _ROUND_ID.fullmatch(text) is None:
        raise ApiError(404, f"no round {text!r} (round ids are whole numbers)")
    return int(text)


async def get_health(request: web.Request) -> web.Response:
    return json_ok(s.HealthOut.from_domain(await request.app[SERVICE_KEY].health()))


async def list_nodes(request: web.Request) -> web.Response:
    found = await request.app[SERVICE_KEY].nodes()
    return json_ok(s.NodesOut(nodes=[s.NodeOut.from_domain(n) for n in found]))


async def get_positions(request: web.Request) -> web.Response:
    # The most polled resource: the same (frozen) Positions is serialized once, however often read.
    current = await request.app[SERVICE_KEY].positions()
    return json_bytes(request.app[POSITIONS_CACHE_KEY].json(current))


async def start_round(request: web.Request) -> web.Response:
    body = await read_body(request, s.RoundIn, empty_is="{}")
    started = await request.app[SERVICE_KEY].start_round(
        RoundRequest(
            polls=body.polls,
            continuous=body.continuous,
            give_up=body.give_up,
            channels=None if body.channels is None else tuple(body.channels),
        )
    )
    return json_ok(s.RoundOut.from_domain(started), status=202)


async def list_rounds(request: web.Request) -> web.Response:
    q = read_query(request, s.RoundsQuery)
    page = await request.app[SERVICE_KEY].list_rounds(q.after, q.limit)
    return json_ok(s.RoundsOut.from_domain(page))


async def get_round(request: web.Request) -> web.Response:
    return json_ok(s.RoundOut.from_domain(await request.app[SERVICE_KEY].get_round(round_id(request))))


async def stop_round(request: web.Request) -> web.Response:
    # A body is optional and ignored, but it must be small and, if present, JSON.
    await read_body(request, s.EmptyIn, empty_is="{}")
    return json_ok(s.RoundOut.from_domain(await request.app[SERVICE_KEY].stop_round(round_id(request))))


async def get_round_positions(request: web.Request) -> web.Response:
    found = await request.app[SERVICE_KEY].round_positions(round_id(request))
    return json_bytes(positions_to_json(found).encode())


async def list_measurements(request: web.Request) -> web.Response:
    q = read_query(request, s.MeasurementsQuery)
    page = await request.app[SERVICE_KEY].measurements(q.round, q.after, q.limit)
    return json_ok(s.MeasurementsOut.from_domain(page))


async def _positions_for(request: web.Request, round_number: int | None) -> Positions:
    service = request.app[SERVICE_KEY]
    return await (service.positions() if round_number is None else service.round_positions(round_number))


async def _answer(
    request: web.Request, round_number: int | None, answer: Callable[..., query.Answer], *args: float
) -> s.QueryOut:
    pos = await _positions_for(request, round_number)
    result = answer(pos, *args)
    return s.QueryOut(
        frame=pos.frame,
        stage=pos.stage,
        round=pos.round,
        nodes=[s.HitOut.from_domain(h) for h in result.hits],
        excluded=list(result.excluded),
    )


async def query_nearest(request: web.Request) -> web.Response:
    q = read_query(request, s.NearestQuery)
    out = await _answer(request, q.round, query.nearest, q.x, q.y)
    return json_ok(s.NearestOut(**out.model_dump(), nearest=out.nodes[0] if out.nodes else None))


async def query_within(request: web.Request) -> web.Response:
    q = read_query(request, s.WithinQuery)
    return json_ok(await _answer(request, q.round, query.within, q.x, q.y, q.r))


async def query_region(request: web.Request) -> web.Response:
    q = read_query(request, s.RegionQuery)
    return json_ok(await _answer(request, q.round, query.region, q.xmin, q.ymin, q.xmax, q.ymax))


async def query_distance(request: web.Request) -> web.Response:
    q = read_query(request, s.DistanceQuery)
    pos = await _positions_for(request, q.round)
    try:
        d = query.distance(pos, q.a, q.b)
    except query.UnknownSensor as err:
        raise ApiError(404, str(err)) from None
    return json_ok(
        s.DistanceOut(
            frame=pos.frame,
            stage=pos.stage,
            round=pos.round,
            a=d.a,
            b=d.b,
            distance=d.distance,
            distance_sd=d.distance_sd,
        )
    )


async def get_calibration(request: web.Request) -> web.Response:
    return json_ok(s.CalibrationOut.from_domain(await request.app[SERVICE_KEY].get_calibration()))


async def put_calibration(request: web.Request) -> web.Response:
    body = await read_body(request, s.CalibrationIn)
    try:
        calibration = calibration_from_dict(body.model_dump(exclude_none=True), "body")
    except InputFileError as err:
        # The body is the [calibration] table itself: its fields without the table's name.
        field = (err.field or "").removeprefix("calibration").removeprefix(".") or "(body)"
        raise ApiError(422, [{"field": field, "problem": err.problem}]) from None
    used = await request.app[SERVICE_KEY].put_calibration(calibration)
    return json_ok(s.CalibrationOut.from_domain(used))


async def delete_calibration(request: web.Request) -> web.Response:
    used = await request.app[SERVICE_KEY].reset_calibration()
    return json_ok(s.CalibrationOut.from_domain(used))


def _anchors_out(anchors: Sequence[Anchor]) -> s.AnchorsOut:
    return s.AnchorsOut([s.AnchorOut.from_domain(a) for a in anchors])


async def get_anchors(request: web.Request) -> web.Response:
    return json_ok(_anchors_out(await request.app[SERVICE_KEY].get_anchors()))


async def put_anchors(request: web.Request) -> web.Response:
    body = await read_body(request, s.AnchorsIn)
    problem = anchor_problem({a.id: (a.x, a.y) for a in body.root})
    if problem is not None:
        raise ApiError(422, [{"field": "(body)", "problem": problem}])
    used = await request.app[SERVICE_KEY].put_anchors([Anchor(a.id, a.x, a.y) for a in body.root])
    return json_ok(_anchors_out(used))


async def delete_anchors(request: web.Request) -> web.Response:
    return json_ok(_anchors_out(await request.app[SERVICE_KEY].reset_anchors()))


async def get_sim_truth(request: web.Request) -> web.Response:
    found = await request.app[SERVICE_KEY].truth()
    if found is None:
        raise ApiError(404, "no ground truth: this is a real sensor network, not the simulator")
    return json_ok(_anchors_out(found))


@dataclass(frozen=True, slots=True)
class Endpoint:
    """One route: what aiohttp dispatches and what the OpenAPI document describes."""

    method: str
    path: str
    handler: Handler
    summary: str
    response: type[BaseModel] | None = None
    status: int = 200
    body: type[BaseModel] | None = None
    query: type[BaseModel] | None = None
    errors: tuple[int, ...] = ()
    media_type: str = "application/json"


API = "/api/v1"

ENDPOINTS: tuple[Endpoint, ...] = (
    Endpoint("GET", f"{API}/health", get_health, "Liveness and the link's state", s.HealthOut),
    Endpoint("GET", f"{API}/nodes", list_nodes, "The known sensors", s.NodesOut),
    Endpoint("GET", f"{API}/positions", get_positions, "The latest positions", s.PositionsOut),
    Endpoint(
        "POST", f"{API}/rounds", start_round, "Start a round", s.RoundOut, 202, body=s.RoundIn, errors=(409,)
    ),
    Endpoint(
        "GET",
        f"{API}/rounds",
        list_rounds,
        "The stored rounds, newest first, paged",
        s.RoundsOut,
        query=s.RoundsQuery,
    ),
    Endpoint("GET", f"{API}/rounds/{{id}}", get_round, "One round", s.RoundOut, errors=(404,)),
    Endpoint(
        "POST",
        f"{API}/rounds/{{id}}/stop",
        stop_round,
        "Stop a round",
        s.RoundOut,
        body=s.EmptyIn,
        errors=(404,),
    ),
    Endpoint(
        "GET",
        f"{API}/rounds/{{id}}/positions",
        get_round_positions,
        "The final positions of a round",
        s.PositionsOut,
        errors=(404, 409),
    ),
    Endpoint(
        "GET",
        f"{API}/measurements",
        list_measurements,
        "A round's raw samples, paged",
        s.MeasurementsOut,
        query=s.MeasurementsQuery,
        errors=(404,),
    ),
    Endpoint(
        "GET",
        f"{API}/query/nearest",
        query_nearest,
        "The sensor nearest a point, with the distance and its uncertainty",
        s.NearestOut,
        query=s.NearestQuery,
        errors=(404, 409),
    ),
    Endpoint(
        "GET",
        f"{API}/query/within",
        query_within,
        "The sensors within r metres of a point",
        s.QueryOut,
        query=s.WithinQuery,
        errors=(404, 409),
    ),
    Endpoint(
        "GET",
        f"{API}/query/region",
        query_region,
        "The sensors inside a rectangle",
        s.QueryOut,
        query=s.RegionQuery,
        errors=(404, 409),
    ),
    Endpoint(
        "GET",
        f"{API}/query/distance",
        query_distance,
        "The distance between two sensors, with its uncertainty",
        s.DistanceOut,
        query=s.DistanceQuery,
        errors=(404, 409),
    ),
    Endpoint("GET", f"{API}/calibration", get_calibration, "The calibration in use", s.CalibrationOut),
    Endpoint(
        "PUT",
        f"{API}/calibration",
        put_calibration,
        "Use and keep a calibration",
        s.CalibrationOut,
        body=s.CalibrationIn,
    ),
    Endpoint(
        "DELETE",
        f"{API}/calibration",
        delete_calibration,
        "Forget the calibration kept: back to the one handed over, the scenario's or the default",
        s.CalibrationOut,
        errors=(409,),
    ),
    Endpoint("GET", f"{API}/anchors", get_anchors, "The anchors in use", s.AnchorsOut),
    Endpoint("PUT", f"{API}/anchors", put_anchors, "Replace the anchors", s.AnchorsOut, body=s.AnchorsIn),
    Endpoint(
        "DELETE", f"{API}/anchors", delete_anchors, "No anchors (the relative frame), kept so", s.AnchorsOut
    ),
    Endpoint(
        "GET",
        f"{API}/sim/truth",
        get_sim_truth,
        "The simulated network's true positions",
        s.AnchorsOut,
        errors=(404,),
    ),
)
