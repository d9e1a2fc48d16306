"""A bare host-side driver for exercising the simulator: the project's codec over a tty, no snapd.wire.link.

It speaks docs/protocol.md's host side at its simplest: stop-and-wait host frames (resent until
ACKed) and a log of every message from the motes. Tests and benchmarks use it to look at the
simulator from outside without depending on the daemon's own link layer. Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from collections.abc import Callable
from dataclasses import dataclass

from snapd.wire import frames, messages


@dataclass(frozen=True, slots=True)
class Heard:
    """A message from a mote, as the host decoded it."""

    src: int
    message: messages.Message


class SimHost:
    """The host side of a pty (or any tty path): open, send, wait for what the motes say."""

    def __init__(
        self, path: str, *, group: int = frames.DEFAULT_GROUP, seq: int = 0x40, keep: bool = True
    ) -> None:
        """``keep``: log every message in ``heard`` (off for long runs: use ``on_message``)."""
        self.path = path
        self.group = group
        self.seq = seq
        self.decoder = frames.FrameDecoder()
        self.acks: asyncio.Queue[int] = asyncio.Queue()
        self.heard: list[Heard] = []
        self.raw_frames: list[frames.MoteFrame] = []
        self._arrived = asyncio.Event()
        self.fd: int | None = None
        self.eof = False
        self.eof_event = asyncio.Event()
        self.keep = keep
        self.bad_messages = 0
        self.on_message: Callable[[Heard], None] | None = None

    async def open(self) -> SimHost:
        self.fd = os.open(self.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        asyncio.get_running_loop().add_reader(self.fd, self._readable)
        return self

    def close(self) -> None:
        if self.fd is not None:
            asyncio.get_running_loop().remove_reader(self.fd)
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None

    def _readable(self) -> None:
        assert self.fd is not None
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.eof = True
            self.eof_event.set()
            asyncio.get_running_loop().remove_reader(self.fd)
            return
        for f in self.decoder.feed(data):
            if isinstance(f, frames.AckFrame):
                self.acks.put_nowait(f.seq)
            elif isinstance(f, frames.MoteFrame):
                try:
                    heard = Heard(f.packet.src, messages.from_packet(f.packet))
                except messages.MessageError:
                    self.bad_messages += 1
                    continue
                if self.keep:
                    self.raw_frames.append(f)
                    self.heard.append(heard)
                if self.on_message is not None:
                    self.on_message(heard)
                self._arrived.set()

    def write_raw(self, data: bytes) -> None:
        assert self.fd is not None
        os.write(self.fd, data)

    async def send_frame(
        self, frame: frames.HostFrame, *, ack_timeout_s: float = 0.5, retries: int = 4
    ) -> int:
        """Write a host frame until its ACK comes; returns how many writes it took."""
        while not self.acks.empty():
            self.acks.get_nowait()
        for attempt in range(1 + retries):
            self.write_raw(frames.encode_frame(frame))
            try:
                async with asyncio.timeout(ack_timeout_s):
                    while await self.acks.get() != frame.seq:
                        pass
                return attempt + 1
            except TimeoutError:
                continue
        raise TimeoutError(f"no ACK of seq {frame.seq}")

    async def send(self, dest: int, message: messages.Message, *, ack_timeout_s: float = 0.5) -> int:
        self.seq = (self.seq + 1) % 256
        packet = messages.to_packet(message, dest=dest, src=frames.SNAP_ADDRESS, group=self.group)
        return await self.send_frame(
            frames.HostFrame(seq=self.seq, packet=packet), ack_timeout_s=ack_timeout_s
        )

    async def wait_for(
        self, match: Callable[[Heard], bool], *, timeout_s: float, count: int = 1
    ) -> list[Heard]:
        """The first ``count`` heard messages matching, waiting up to ``timeout_s``."""
        async with asyncio.timeout(timeout_s):
            while True:
                found = [h for h in self.heard if match(h)]
                if len(found) >= count:
                    return found[:count]
                self._arrived.clear()
                await self._arrived.wait()

    async def quiet(self, seconds: float) -> None:
        await asyncio.sleep(seconds)

    def of(self, kind: type[messages.Message], src: int | None = None) -> list[Heard]:
        return [h for h in self.heard if isinstance(h.message, kind) and (src is None or h.src == src)]
