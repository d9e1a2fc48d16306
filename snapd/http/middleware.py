"""Middlewares: JSON errors for every 4xx; the guard of state-changing requests (origin, body
size, bearer token, content type); and a last-resort catch-all that logs a bug and answers a
JSON 500 instead of aiohttp's HTML page.

Order (outermost first): ``error_middleware`` then ``auth_middleware``; so a 401 is JSON too.
"""

from __future__ import annotations

import hmac
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from aiohttp import web
from pydantic import ValidationError

from snapd.domain import Conflict, InvalidRequest, UnknownRound
from snapd.errors import SnapdError
from snapd.http.keys import OWN_HOSTS_KEY, OWN_ORIGINS_KEY, SETTINGS_KEY, STATS_KEY
from snapd.http.origins import is_foreign, is_own_host, own_origins
from snapd.http.schemas import ErrorOut

log = logging.getLogger("snapd.http")

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})

_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    413: "body_too_large",
    415: "unsupported_media_type",
    422: "invalid_request",
}


class ApiError(Exception):
    """An answer with a 4xx status: ``{"error": code, "detail": detail}``."""

    def __init__(
        self, status: int, detail: Any, *, code: str | None = None, headers: dict[str, str] | None = None
    ):
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.code = code or _CODES.get(status, "error")
        self.detail = detail
        self.headers = headers or {}


def error_response(
    status: int, code: str, detail: Any, headers: dict[str, str] | None = None
) -> web.Response:
    body = ErrorOut(error=code, detail=detail).model_dump_json()
    return web.Response(status=status, body=body, content_type="application/json", headers=headers)


def validation_detail(err: ValidationError) -> list[dict[str, str]]:
    """Pydantic's problems as ``[{"field": "polls", "problem": "..."}]`` (no echo of inputs)."""
    out = []
    for problem in err.errors(include_url=False, include_input=False):
        where = ".".join(str(part) for part in problem["loc"])
        out.append({"field": where or "(body)", "problem": problem["msg"].removeprefix("Value error, ")})
    return out


@web.middleware
async def error_middleware(request: web.Request, handler: Handler) -> web.StreamResponse:
    stats = request.app[STATS_KEY]
    try:
        response = await handler(request)
    except ApiError as err:
        response = error_response(err.status, err.code, err.detail, err.headers)
    except UnknownRound as err:
        response = error_response(404, "not_found", str(err))
    except Conflict as err:
        response = error_response(409, "conflict", str(err))
    except InvalidRequest as err:
        response = error_response(422, "invalid_request", str(err))
    except SnapdError as err:
        # Not the request's fault, but an error the daemon explains (a full disk, say): 503
        # with its message, logged once, not counted as a bug.
        log.error("%s %s: %s", request.method, request.path, err)
        response = error_response(503, "unavailable", str(err))
    except web.HTTPException as err:
        if err.status < 400:
            raise  # redirects and the like stay aiohttp's
        headers = {"Allow": err.headers["Allow"]} if "Allow" in err.headers else None
        detail = err.reason
        if isinstance(err, web.HTTPRequestEntityTooLarge):
            detail = f"the body is larger than {request.app[SETTINGS_KEY].http.max_body_bytes} bytes (http.max_body_bytes)"
        elif isinstance(err, web.HTTPNotFound):
            detail = f"no such resource: {request.path}"
        elif isinstance(err, web.HTTPMethodNotAllowed):
            detail = f"{request.method} is not allowed on {request.path}"
        response = error_response(err.status, _CODES.get(err.status, "error"), detail, headers)
    except Exception:
        # A bug. Answer in JSON (never aiohttp's HTML page), log it with the traceback, count it.
        stats.internal_errors += 1
        log.exception("internal error answering %s %s", request.method, request.path)
        response = error_response(500, "internal_error", "a bug in snapd: see its log")
    stats.responses[response.status] += 1
    return response


def _own_origins(request: web.Request) -> frozenset[str]:
    """The daemon's own origins for the socket this request came in on (cached per port)."""
    sockname = request.transport.get_extra_info("sockname") if request.transport is not None else None
    http = request.app[SETTINGS_KEY].http
    port = sockname[1] if isinstance(sockname, tuple) and len(sockname) >= 2 else http.port
    cache = request.app[OWN_ORIGINS_KEY]
    if port not in cache:
        cache[port] = own_origins(http.host, port, http.allowed_origins)
    return cache[port]


@web.middleware
async def auth_middleware(request: web.Request, handler: Handler) -> web.StreamResponse:
    """On loopback, every request's ``Host`` must name the daemon (403: a DNS-rebinding page).
    What a request that changes state must pass, in this order: its ``Origin``, if it has
    one, is the daemon's own or allowed (else 403: another web page sent it); its announced body
    is within the limit (413); with a token configured, it carries ``Bearer TOKEN`` (401); a POST
    or PUT says ``Content-Type: application/json``, even with an empty body (415: what a page
    may send cross-site without asking, a form or a no-cors fetch, cannot say so)."""
    hosts = request.app[OWN_HOSTS_KEY]
    if hosts and not is_own_host(request.headers.get("Host"), hosts):
        raise ApiError(
            403,
            f"Host {request.headers['Host']!r} does not name this daemon: on loopback it answers to"
            " localhost, 127.0.0.1 and [::1] (and the hosts of http.allowed_origins), not to a name"
            " that another web site's DNS points here",
        )
    writes = request.method not in SAFE_METHODS
    if writes and is_foreign(request.headers.get("Origin"), _own_origins(request)):
        raise ApiError(
            403,
            f"a web page at {request.headers['Origin']} may not change this daemon's state"
            " (its own pages and http.allowed_origins may)",
        )
    limit = request.app[SETTINGS_KEY].http.max_body_bytes
    if request.content_length is not None and request.content_length > limit:
        raise ApiError(413, f"the body is larger than {limit} bytes (http.max_body_bytes)")
    token = request.app[SETTINGS_KEY].http.api_token
    if token and writes:
        scheme, _, given = request.headers.get("Authorization", "").partition(" ")
        if scheme.lower() != "bearer" or not hmac.compare_digest(given.strip().encode(), token.encode()):
            raise ApiError(
                401,
                "this request changes state: send Authorization: Bearer <http.api_token>",
                headers={"WWW-Authenticate": 'Bearer realm="snapd"'},
            )
    routed = request.match_info.http_exception is None  # a 404 or 405 stays one
    if request.method in ("POST", "PUT") and routed and not _says_json(request):
        sent = request.headers.get("Content-Type")
        but = f", not {sent}" if sent else ""
        raise ApiError(415, f"send Content-Type: application/json (an empty body too){but}")
    return await handler(request)


def _says_json(request: web.Request) -> bool:
    # aiohttp reports a missing Content-Type as application/octet-stream: look at the header.
    return "Content-Type" in request.headers and request.content_type == "application/json"
