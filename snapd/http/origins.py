"""Which web pages may change the daemon's state: its own, and those in ``http.allowed_origins``.

A browser names the page behind a request in its ``Origin`` header (on every POST, PUT and DELETE,
same-origin ones included); a request without one comes from a program (curl, a script), not
from a page. The daemon's own origin is ``http://HOST:PORT`` of the address it listens on: the
configured host and the port of the socket the request came in on (the configured one, or the
one the OS gave for port 0), never the request's ``Host`` header, which a DNS-rebinding page
controls. On loopback, ``localhost``, ``127.0.0.1`` and ``[::1]`` name the same daemon; a
wildcard address (``0.0.0.0``, ``::``) answers on loopback too.

Listening on loopback, the daemon also answers only requests whose ``Host`` names it (a loopback
name or address, or the host of an allowed origin): a page whose own name an attacker's DNS
points at 127.0.0.1 (DNS rebinding) is same-origin with whatever answers there, and could read
every answer (positions, measurements, the calibration), though ``Origin`` keeps it from writing.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Iterable
from urllib.parse import urlsplit

from snapd.config import canonical_origin, is_loopback

_LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "[::1]")
_WILDCARD_HOSTS = ("0.0.0.0", "::")


def own_origins(host: str, port: int, allowed: Iterable[str] = ()) -> frozenset[str]:
    """The origins whose pages may change state, canonical (``config.canonical_origin``)."""
    hosts: set[str] = set()
    if host not in _WILDCARD_HOSTS:
        hosts.add(f"[{host}]" if ":" in host else host)
    if is_loopback(host) or host in _WILDCARD_HOSTS:
        hosts.update(_LOOPBACK_HOSTS)
    return frozenset({canonical_origin(f"http://{h}:{port}") for h in hosts} | set(allowed))


def is_foreign(header: str | None, own: frozenset[str]) -> bool:
    """True when an ``Origin`` header is present and is none of ``own`` (``null``, the origin of
    a sandboxed frame or a local file, included)."""
    if header is None:
        return False
    try:
        return canonical_origin(header) not in own
    except ValueError:
        return True


def _hostname(authority: str) -> str | None:
    """The host of a ``Host`` header or an origin's authority, lower case, without brackets or
    port; None when it is not one."""
    try:
        name = urlsplit(f"//{authority.strip()}").hostname
    except ValueError:
        return None
    return name.rstrip(".") if name else None


def own_hosts(allowed: Iterable[str] = ()) -> frozenset[str]:
    """The host names a loopback daemon answers to besides loopback addresses: ``localhost``
    and the hosts of ``http.allowed_origins`` (a reverse proxy's name)."""
    names = {_hostname(urlsplit(origin).netloc) for origin in allowed}
    return frozenset({"localhost"} | {n for n in names if n})


def is_own_host(header: str | None, hosts: frozenset[str]) -> bool:
    """True when a ``Host`` header names this loopback daemon: absent (HTTP/1.0, a program),
    a loopback address, ``localhost`` (or a name under ``.localhost``, RFC 6761), or one of
    ``hosts``."""
    if header is None:
        return True
    name = _hostname(header)
    if name is None:
        return False
    if name in hosts or name.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False
