"""The HTTP client of the daemon's API that ``snapd status``, ``nodes``, ``positions``, ``rounds``
and ``calibration`` share.

It is the standard library's ``http.client``, not aiohttp: a command makes one to three calls and
exits, so an event loop buys nothing, and importing aiohttp alone takes longer (0.68 s cold on
this 2-core machine under load, http.client 0.1 s) than the calls themselves. The event stream
(``snapd positions --watch``) is lines over one chunked response, which ``http.client`` decodes.
It reads no ``*_proxy`` variable: the daemon is normally on the loopback interface, where a proxy
would only be in the way.

Where the daemon is and its token: ``--url`` and ``--token``, else the configuration (``--config
FILE``, with the ``SNAPD_HTTP__LISTEN``, ``SNAPD_HTTP__API_TOKEN`` and ``SNAPD_HTTP__API_TOKEN_FILE``
variables over it, exactly as ``snapd run`` reads them), else ``http://127.0.0.1:8080`` and no
token.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import re
import socket
import urllib.parse
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from snapd.errors import EXIT_FAILURE, SnapdError, UsageError

DEFAULT_URL = "http://127.0.0.1:8080"
API = "/api/v1"
TIMEOUT_S = 10.0  # one answer; the event stream waits longer (see STREAM_TIMEOUT_S)
# The stream gets a comment line every http.sse_heartbeat_s (15 s by default): silence for this
# long means the connection is dead, and the stream is reopened.
STREAM_TIMEOUT_S = 60.0
OPENING = re.compile(r": boot (?P<boot>\S+?)(?:, after (?P<after>\S+))?")


class DaemonUnreachable(SnapdError):
    """No daemon answers at the address (connection refused, no such host, timed out)."""

    exit_code = EXIT_FAILURE


class ApiFailure(SnapdError):
    """The daemon answered with an error: its status, code and detail, in one line."""

    exit_code = EXIT_FAILURE

    def __init__(self, method: str, path: str, status: int, message: str) -> None:
        super().__init__(f"{method} {path}: {status} {message}")
        self.status = status


def add_connection_options(parser: argparse.ArgumentParser) -> None:
    """The options every client command has."""
    parser.add_argument(
        "--url",
        metavar="URL",
        help=f"the daemon's address (default: the configuration's, else {DEFAULT_URL})",
    )
    parser.add_argument(
        "--token",
        metavar="TOKEN",
        help="the API token (default: SNAPD_HTTP__API_TOKEN, else the configuration's)",
    )
    parser.add_argument(
        "--config", metavar="FILE", help="read [http] listen and api_token(_file) from this snapd.toml"
    )
    parser.add_argument("--json", action="store_true", help="print the daemon's JSON instead of a table")


@dataclass(frozen=True, slots=True)
class Target:
    """Where the daemon is: scheme, host and port, and the token to send (or none)."""

    scheme: str
    host: str
    port: int
    token: str | None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_url(text: str) -> tuple[str, str, int]:
    """``http://HOST[:PORT]`` (or ``HOST:PORT``) -> (scheme, host, port); UsageError otherwise."""
    raw = text if "://" in text else f"http://{text}"
    try:
        parts = urllib.parse.urlsplit(raw)
        port = parts.port
    except ValueError as err:
        raise UsageError(f"--url {text!r}: {err}") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise UsageError(f"--url wants http://HOST:PORT (e.g. {DEFAULT_URL}), not {text!r}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise UsageError(f"--url is the daemon's address without a path (e.g. {DEFAULT_URL}), not {text!r}")
    return parts.scheme, parts.hostname, port or (443 if parts.scheme == "https" else 80)


def _connect_host(listen_host: str) -> str:
    """The address to reach a daemon listening on ``listen_host`` (0.0.0.0 and :: mean every
    interface, so the loopback one answers)."""
    return {"0.0.0.0": "127.0.0.1", "::": "::1", "": "127.0.0.1"}.get(listen_host, listen_host)


def resolve_target(args: argparse.Namespace, env: Mapping[str, str] | None = None) -> Target:
    """The daemon's address and token from the options, the environment and the configuration."""
    env = os.environ if env is None else env
    token: str | None = args.token or None
    url: str | None = args.url or None
    configured = bool(args.config) or any(name.startswith("SNAPD_HTTP__") for name in env)
    if configured and (url is None or token is None):
        # The daemon's own reader: the same file, the same variables, the same checks. Only
        # imported when needed (it brings pydantic, 0.3 s).
        from snapd.config import load_settings, split_listen

        settings = load_settings(args.config, env=env)
        if url is None:
            host, port = split_listen(settings.http.listen)
            url = f"http://{_bracket(_connect_host(host))}:{port}"
        if token is None:
            token = settings.http.api_token or None
    scheme, host, port = parse_url(url or DEFAULT_URL)
    return Target(scheme, host, port, token)


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


@dataclass(frozen=True, slots=True)
class Event:
    """One server-sent event: its kind, id and decoded JSON data."""

    kind: str
    id: str | None
    data: Any


class Client:
    """Calls to one daemon. Every failure is a ``SnapdError`` whose message is one line."""

    def __init__(self, target: Target, timeout_s: float = TIMEOUT_S) -> None:
        self.target = target
        self.timeout_s = timeout_s

    def _connection(self, timeout_s: float) -> http.client.HTTPConnection:
        cls = http.client.HTTPSConnection if self.target.scheme == "https" else http.client.HTTPConnection
        return cls(self.target.host, self.target.port, timeout=timeout_s)

    def _headers(self, body: bytes | None) -> dict[str, str]:
        headers = {"Accept": "application/json", "User-Agent": "snapd-cli"}
        if body is not None:
            headers["Content-Type"] = "application/json"
        if self.target.token:
            headers["Authorization"] = f"Bearer {self.target.token}"
        return headers

    def _unreachable(self, err: OSError) -> DaemonUnreachable:
        if isinstance(err, ConnectionRefusedError):
            why = "connection refused"
        elif isinstance(err, socket.gaierror):
            why = f"cannot resolve {self.target.host}"
        elif isinstance(err, TimeoutError):
            why = "no answer in time"
        else:
            why = err.strerror or str(err) or type(err).__name__
        return DaemonUnreachable(
            f"cannot reach the daemon at {self.target.url} ({why}): is `snapd run` running there?"
        )

    def request(
        self, method: str, path: str, body: Any = None, query: Mapping[str, Any] | None = None
    ) -> Any:
        """``method API+path`` -> the decoded JSON answer (2xx); ApiFailure otherwise."""
        full = API + path
        if query:
            full += "?" + urllib.parse.urlencode({k: v for k, v in query.items() if v is not None})
        data = None if body is None else json.dumps(body).encode()
        conn = self._connection(self.timeout_s)
        try:
            conn.request(method, full, body=data, headers=self._headers(data))
            resp = conn.getresponse()
            raw = resp.read()
        except (OSError, http.client.HTTPException) as err:
            if isinstance(err, OSError):
                raise self._unreachable(err) from None
            raise DaemonUnreachable(
                f"{self.target.url} did not answer as snapd does ({type(err).__name__}: {err})"
            ) from None
        finally:
            conn.close()
        decoded = _json_or_none(raw)
        if 200 <= resp.status < 300:
            if decoded is None and raw.strip():
                raise ApiFailure(method, full, resp.status, "the answer is not JSON: is this a snapd daemon?")
            return decoded
        raise ApiFailure(method, full, resp.status, _problem(resp.status, decoded, self.target))

    def get(self, path: str, **query: Any) -> Any:
        return self.request("GET", path, query=query)

    def post(self, path: str, body: Any = None) -> Any:
        return self.request("POST", path, {} if body is None else body)

    def put(self, path: str, body: Any) -> Any:
        return self.request("PUT", path, body)

    def delete(self, path: str) -> Any:
        return self.request("DELETE", path)

    def events(self, last_event_id: str | None = None) -> Iterator[Event]:
        """The event stream from ``last_event_id`` (or from now), until the daemon ends it.

        First an ``open`` pseudo-event from the stream's opening comment (its id: the last event
        before the stream, when it replays nothing; else None). Other comment lines (the
        heartbeat) and blocks with no data are not events. Raises DaemonUnreachable when the
        connection cannot be made or dies silently."""
        path = f"{API}/events"
        headers = self._headers(None)
        headers["Accept"] = "text/event-stream"
        if last_event_id:
            headers["Last-Event-ID"] = last_event_id
        conn = self._connection(STREAM_TIMEOUT_S)
        try:
            try:
                conn.request("GET", path, headers=headers)
                resp = conn.getresponse()
            except OSError as err:
                raise self._unreachable(err) from None
            if resp.status != 200:
                raise ApiFailure(
                    "GET", path, resp.status, _problem(resp.status, _json_or_none(resp.read()), self.target)
                )
            kind, event_id, data = "message", None, list[str]()
            while True:
                try:
                    line = resp.readline()
                except (OSError, http.client.HTTPException) as err:
                    if isinstance(err, OSError) and not isinstance(err, TimeoutError):
                        return  # the connection was cut: the caller reopens from the last id
                    raise DaemonUnreachable(f"the event stream of {self.target.url} went silent") from None
                if not line:
                    return  # the daemon ended the stream (shutdown, or this client lagged)
                text = line.decode("utf-8", errors="replace").rstrip("\r\n")
                if text == "":
                    if data:
                        yield Event(kind, event_id, _json_or_none("\n".join(data).encode()))
                    kind, event_id, data = "message", None, list[str]()
                    continue
                if text.startswith(":"):
                    # The opening comment, ": boot B[, after ID]": an "open" pseudo-event whose id
                    # is where a stream that replays nothing starts (heartbeats are skipped).
                    opening = OPENING.fullmatch(text)
                    if opening is not None:
                        yield Event("open", opening.group("after"), None)
                    continue
                field, _, value = text.partition(":")
                value = value.removeprefix(" ")
                if field == "event":
                    kind = value
                elif field == "data":
                    data.append(value)
                elif field == "id":
                    event_id = value
        finally:
            conn.close()


def _json_or_none(raw: bytes) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None


def _problem(status: int, body: Any, target: Target) -> str:
    """The daemon's error answer in words: its code and detail (a 422's problems listed)."""
    if status == 401:
        how = "the token was refused" if target.token else "it needs the API token"
        return f"{how}: pass --token, or set SNAPD_HTTP__API_TOKEN, or --config with [http] api_token"
    if not isinstance(body, dict):
        return http.client.responses.get(status, "error")
    code = body.get("error", "error")
    detail = body.get("detail")
    if isinstance(detail, list):
        detail = "; ".join(
            f"{item.get('field')}: {item.get('problem')}" if isinstance(item, dict) else str(item)
            for item in detail
        )
    return f"{code}: {detail}" if detail else str(code)
