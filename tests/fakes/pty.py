"""A FakeRelay behind a real pseudo-terminal, reachable through a symlink (as udev provides).

``plug()`` opens a new pty pair and points the symlink at its slave; ``unplug()`` closes the
master, as pulling the USB cable does. The same FakeRelay (the same network) answers across
plugs.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from pathlib import Path
from typing import Any

from tests.fakes.relay import FakeRelay


class PtyRelay:
    def __init__(self, path: Path, **relay_options: Any) -> None:
        self.path = path
        self.relay = FakeRelay(send=self._write, **relay_options)
        self._master: int | None = None
        self._slave: int | None = None
        self.plugs = 0

    def plug(self) -> None:
        """A new pty behind ``path`` (the symlink is replaced atomically)."""
        master, slave = os.openpty()
        tty.setraw(slave)  # no line discipline on the bytes, before the host even opens it
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path.with_name(self.path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)
        asyncio.get_running_loop().add_reader(master, self._readable, master)
        self.plugs += 1

    def unplug(self) -> None:
        """Close the master side: the host's reads fail."""
        master, slave, self._master, self._slave = self._master, self._slave, None, None
        if master is not None:
            asyncio.get_running_loop().remove_reader(master)
            os.close(master)
        if slave is not None:
            os.close(slave)

    def _readable(self, master: int) -> None:
        try:
            data = os.read(master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: the host closed its side; the pty stays until unplugged
            return
        self.relay.feed(data)

    def _write(self, data: bytes) -> None:
        if self._master is None:
            return  # unplugged: the bytes go nowhere, as on a pulled cable
        view = memoryview(data)
        while view:
            try:
                view = view[os.write(self._master, view) :]
            except BlockingIOError:
                # The pty buffer is full (a slow host): in tests this means a bug, not a wait.
                raise RuntimeError("pty buffer full: the host is not reading") from None
