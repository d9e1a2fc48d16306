"""Which web pages may change the daemon's state: its own, and those in ``http.allowed_origins``.

A browser names the page behind a request in its ``Origin`` header (on every POST, PUT and DELETE,
same-origin ones included); a request without one comes from a program (curl, a script), not
from a page. The daemon's own origin is ``http://HOST:PORT`` of the address it listens on: the
configured host and the port of the socket the request came in on (the configured one, or the
one the OS gave for port 0), never the request's ``Host`` header, which a DNS-rebinding page
controls. On loopback, ``localhost``, ``127.0.0.1`` and ``[::1]`` name the same daemon; a
wildcard address (``0.0.0.0``, ``::``) answers on loopback too.
"""

from __future__ import annotations

from collections.abc import Iterable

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
