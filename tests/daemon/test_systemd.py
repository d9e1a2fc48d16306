"""sd_notify against real AF_UNIX datagram sockets (a path and the abstract namespace)."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from snapd.daemon import systemd


@pytest.fixture
def path_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, dict[str, str]]]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(tmp_path / "notify"))
    sock.settimeout(5)
    yield sock, {"NOTIFY_SOCKET": str(tmp_path / "notify")}
    sock.close()


def test_ready_status_watchdog_stopping(path_socket: tuple[socket.socket, dict[str, str]]) -> None:
    sock, env = path_socket
    assert systemd.ready("up: 5 sensors\nround 3", env=env)
    assert sock.recv(4096).decode() == f"READY=1\nSTATUS=up: 5 sensors round 3\nMAINPID={os.getpid()}"
    assert systemd.status("discovering", env=env)
    assert sock.recv(4096) == b"STATUS=discovering"
    assert systemd.watchdog(env=env)
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert systemd.watchdog("ok", env=env)
    assert sock.recv(4096) == b"WATCHDOG=1\nSTATUS=ok"
    assert systemd.stopping(env=env)
    assert sock.recv(4096) == b"STOPPING=1\nSTATUS=stopping"


def test_reloading_carries_the_monotonic_time(path_socket: tuple[socket.socket, dict[str, str]]) -> None:
    sock, env = path_socket
    before = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
    assert systemd.reloading(env=env)
    first, second = sock.recv(4096).decode().split("\n")
    assert first == "RELOADING=1"
    assert second.startswith("MONOTONIC_USEC=")
    assert int(second.removeprefix("MONOTONIC_USEC=")) >= before


def test_the_abstract_namespace() -> None:
    name = f"snapd-test-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(5)
        assert systemd.notify("READY=1", env={"NOTIFY_SOCKET": "@" + name})
        assert sock.recv(4096) == b"READY=1"


def test_no_manager_means_no_op(tmp_path: Path) -> None:
    assert not systemd.notify("READY=1", env={})
    assert not systemd.notify("READY=1", env={"NOTIFY_SOCKET": "vsock:2:1234"})
    # A socket that vanished: the notification is lost, the daemon goes on.
    assert not systemd.notify("READY=1", env={"NOTIFY_SOCKET": str(tmp_path / "gone")})


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "junk"}, None),
        ({"WATCHDOG_USEC": "30000000"}, 30.0),
        ({"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": str(os.getpid())}, 2.5),
        ({"WATCHDOG_USEC": "2500000", "WATCHDOG_PID": "1"}, None),
    ],
)
def test_watchdog_period(env: dict[str, str], expected: float | None) -> None:
    assert systemd.watchdog_period_s(env) == expected
