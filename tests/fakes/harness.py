"""Wiring for link tests: a FakeRelay behind a FakeConnection, and openers that hand them out."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from snapd.wire.transport import Connection
from tests.fakes.relay import FakeRelay
from tests.fakes.transport import PERFECT, FakeConnection, WireProfile
from tests.timeouts import scaled


@dataclass
class FakePort:
    """One plug-in of the fake serial port: the host's connection and the relay behind it."""

    conn: FakeConnection
    relay: FakeRelay


def fake_port(profile: WireProfile = PERFECT, node_ids: Iterable[int] = (1, 2, 3)) -> FakePort:
    relay: FakeRelay | None = None

    def to_device(data: bytes) -> None:
        assert relay is not None
        relay.feed(data)

    conn = FakeConnection(to_device, profile)
    relay = FakeRelay(send=conn.to_host, node_ids=tuple(node_ids))
    return FakePort(conn, relay)


@dataclass
class FakeOpener:
    """An opener that plugs in a new FakePort on every call (after ``failures`` failed opens)."""

    profile: WireProfile = PERFECT
    node_ids: tuple[int, ...] = (1, 2, 3)
    failures: list[BaseException] = field(default_factory=list)
    ports: list[FakePort] = field(default_factory=list)
    calls: int = 0

    async def __call__(self) -> Connection:
        self.calls += 1
        if self.failures:
            raise self.failures.pop(0)
        port = fake_port(self.profile, self.node_ids)
        self.ports.append(port)
        return port.conn

    @property
    def current(self) -> FakePort:
        return self.ports[-1]


async def wait_until(condition: Callable[[], bool], timeout_s: float = scaled(20.0)) -> None:
    """Poll ``condition`` until it holds; TimeoutError (a failed test) after ``timeout_s``
    stretched by SNAPD_TEST_TIMEOUT_SCALE: a bound on a hang, so generous (it returns as soon as
    the condition holds)."""
    async with asyncio.timeout(scaled(timeout_s)):
        while not condition():  # noqa: ASYNC110 - the conditions are counters, with no event to wait on
            await asyncio.sleep(0.002)
