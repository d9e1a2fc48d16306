"""A FakeRelay behind a real pseudo-terminal: the host opens the slave path like any tty."""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import AsyncIterator, Iterable

from tests.fakes.relay import FakeRelay


class PtyRelay:
    """Serves ``relay`` on the master side of a fresh pty; ``path`` is the slave device."""

    def __init__(self, node_ids: Iterable[int]) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.relay = FakeRelay(send=self._write, node_ids=tuple(node_ids))
        self.paused = False
        """While True, bytes from the host are read and dropped (a relay that has gone deaf)."""
        os.set_blocking(self._master, False)
        asyncio.get_running_loop().add_reader(self._master, self._readable)

    def _readable(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except BlockingIOError:
            return
        except OSError:
            asyncio.get_running_loop().remove_reader(self._master)
            return
        if not self.paused:
            self.relay.feed(data)

    def _write(self, data: bytes) -> None:
        os.write(self._master, data)

    def close(self) -> None:
        asyncio.get_running_loop().remove_reader(self._master)
        for fd in (self._master, self._slave):
            with contextlib.suppress(OSError):
                os.close(fd)


@contextlib.asynccontextmanager
async def pty_relay(node_ids: Iterable[int] = (1, 2, 3, 4)) -> AsyncIterator[PtyRelay]:
    served = PtyRelay(node_ids)
    try:
        yield served
    finally:
        served.close()
