"""A fake serial port: a ``snapd.wire.transport.Connection`` wired to a device-side callback.

What the host writes reaches ``device`` (a ``FakeRelay.feed``, say); what the device sends with
``to_host`` is read by the host. Both directions go through the same imperfections: chunking
(whole writes, or one byte at a time), seeded random loss of whole writes, and a delay per write.
``unplug()`` makes the host's next read fail, as a pulled cable does.
"""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class WireProfile:
    """How a fake port mangles traffic; seeded, so every run mangles it the same way."""

    name: str = "perfect"
    byte_at_a_time: bool = False
    loss: float = 0.0
    """Probability that one write (a frame, usually) is lost whole."""
    delay_s: float = 0.0
    seed: int = 0


PERFECT = WireProfile()
MATRIX = (
    PERFECT,
    WireProfile("bytewise", byte_at_a_time=True),
    WireProfile("lossy", loss=0.2, seed=7),
    WireProfile("delayed", delay_s=0.003),
    WireProfile("lossy-bytewise-delayed", byte_at_a_time=True, loss=0.2, delay_s=0.002, seed=11),
)


class FakeConnection:
    """The host side of a fake serial port."""

    def __init__(self, device: Callable[[bytes], None], profile: WireProfile = PERFECT) -> None:
        self._device = device
        self.profile = profile
        self._rng = random.Random(profile.seed)
        self._inbox: asyncio.Queue[tuple[bytes, bool] | BaseException] = asyncio.Queue()
        self.closed = False
        self.written: list[bytes] = []
        self.lost_writes = 0

    def _chunks(self, data: bytes) -> list[bytes]:
        if self._rng.random() < self.profile.loss:
            self.lost_writes += 1
            return []
        if self.profile.byte_at_a_time:
            return [data[i : i + 1] for i in range(len(data))]
        return [data]

    # -- the device's side ----------------------------------------------------------------------

    def to_host(self, data: bytes) -> None:
        """The device sends ``data`` to the host (synchronous; delays apply on the host's read)."""
        if self.closed:
            return
        for i, chunk in enumerate(self._chunks(data)):
            self._inbox.put_nowait((chunk, i == 0))  # the delay is per write, not per byte

    def unplug(self, reason: str = "device disconnected") -> None:
        """The host's pending or next read fails with OSError."""
        self._inbox.put_nowait(OSError(reason))

    def hang_up(self) -> None:
        """The host's pending or next read sees end of stream."""
        self._inbox.put_nowait((b"", False))

    # -- snapd.wire.transport.Connection -------------------------------------------------------------

    async def read(self) -> bytes:
        item = await self._inbox.get()
        if isinstance(item, BaseException):
            raise item
        chunk, delayed = item
        if self.profile.delay_s and delayed:
            await asyncio.sleep(self.profile.delay_s)
        return chunk

    async def write(self, data: bytes) -> None:
        if self.closed:
            raise OSError("fake port closed")
        self.written.append(data)
        if self.profile.delay_s:
            await asyncio.sleep(self.profile.delay_s)
        for chunk in self._chunks(data):
            self._device(chunk)

    async def close(self) -> None:
        self.closed = True
