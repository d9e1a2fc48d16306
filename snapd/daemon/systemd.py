"""sd_notify(3) written against systemd's documented protocol, without libsystemd.

The service manager passes ``NOTIFY_SOCKET``: a path of an ``AF_UNIX`` datagram socket, or, when
it starts with ``@``, a name in the abstract namespace (the ``@`` stands for a leading NUL byte).
A notification is one datagram of newline-separated ``KEY=VALUE`` assignments: ``READY=1``,
``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``, ``RELOADING=1`` (with ``MONOTONIC_USEC=``, the
time of the reload on CLOCK_MONOTONIC in microseconds, since systemd 253), ``MAINPID=``.
``WATCHDOG_USEC`` (and ``WATCHDOG_PID``, if set, naming this process) asks for ``WATCHDOG=1``
more often than every that many microseconds. Outside systemd every call is a no-op.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import Mapping

log = logging.getLogger("snapd.daemon.systemd")


def _address(env: Mapping[str, str]) -> str | None:
    path = env.get("NOTIFY_SOCKET", "")
    if not path:
        return None
    if path.startswith("@"):
        return "\0" + path[1:]
    if path.startswith("/"):
        return path
    # vsock:CID:PORT (systemd 254, for VMs) and relative paths are not for a service like this one.
    log.debug("NOTIFY_SOCKET=%r is not a Unix socket path: notifications off", path)
    return None


def notify(state: str, *, env: Mapping[str, str] | None = None) -> bool:
    """Send ``state`` (``KEY=VALUE`` lines) to the service manager; False if there is none.

    Never raises: a lost notification must not take the daemon down (a missed READY=1 or
    WATCHDOG=1 is systemd's to act on). Failures are logged at debug level.
    """
    address = _address(os.environ if env is None else env)
    if address is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.connect(address)
            sock.sendall(state.encode("utf-8"))
    except OSError as err:
        log.debug("sd_notify to %r failed: %s", address, err)
        return False
    return True


def watchdog_period_s(env: Mapping[str, str] | None = None) -> float | None:
    """The watchdog timeout in seconds if systemd expects pings from this process, else None."""
    env = os.environ if env is None else env
    usec = env.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    pid = env.get("WATCHDOG_PID", "")
    if pid and (not pid.isdigit() or int(pid) != os.getpid()):
        return None  # meant for another process (e.g. a parent that forked us)
    return int(usec) / 1_000_000


def ready(status: str, *, env: Mapping[str, str] | None = None) -> bool:
    return notify(f"READY=1\nSTATUS={_one_line(status)}\nMAINPID={os.getpid()}", env=env)


def status(text: str, *, env: Mapping[str, str] | None = None) -> bool:
    return notify(f"STATUS={_one_line(text)}", env=env)


def watchdog(status_text: str | None = None, *, env: Mapping[str, str] | None = None) -> bool:
    state = "WATCHDOG=1" if status_text is None else f"WATCHDOG=1\nSTATUS={_one_line(status_text)}"
    return notify(state, env=env)


def reloading(*, env: Mapping[str, str] | None = None) -> bool:
    """RELOADING=1 with MONOTONIC_USEC (required with Type=notify-reload; harmless with notify).
    Send ``ready()`` again when the reload is done."""
    usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    return notify(f"RELOADING=1\nMONOTONIC_USEC={usec}", env=env)


def stopping(*, env: Mapping[str, str] | None = None) -> bool:
    return notify("STOPPING=1\nSTATUS=stopping", env=env)


def _one_line(text: str) -> str:
    # A newline would start a new assignment: STATUS is one line.
    return " ".join(text.splitlines())
