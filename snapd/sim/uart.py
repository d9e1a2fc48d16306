"""The relay's serial side: TinyOS 2.x framing toward the SNAP, paced at the line's baud rate.

docs/protocol.md sections 1 and 2, mote side: every host frame with a good CRC is ACKed; a repeat (the same
seq and identical bytes as the last frame ACKed) is ACKed again and not acted on; any other
frame is new, whatever its seq. Frames toward the host go out one at a time at the baud rate,
ACKs first. Line faults (garbage, corrupted bytes, duplicates) are injected here.
"""

from __future__ import annotations

import asyncio
import logging
import math
import random
from collections import Counter, deque
from collections.abc import Callable
from typing import Protocol

from snapd.sim.faults import Duplicates, Fault, LineNoise
from snapd.sim.timing import SimClock, serial_time_s
from snapd.wire import AckFrame, AmPacket, FrameDecoder, FrameError, HostFrame, MoteFrame, encode_frame

log = logging.getLogger(__name__)


class Port(Protocol):
    """Where the relay's bytes go: the master side of a pty, or a TCP connection."""

    async def write(self, data: bytes) -> None: ...


class RelayUart:
    """The relay's UART. ``deliver`` gets each new host packet (after its ACK is queued)."""

    def __init__(
        self,
        clock: SimClock,
        baudrate: int,
        deliver: Callable[[AmPacket], None],
        *,
        faults: tuple[Fault, ...] = (),
        queue_limit: int = 64,
        seed: int = 0,
    ) -> None:
        self.clock = clock
        self.baudrate = baudrate
        self.deliver = deliver
        self.queue_limit = queue_limit
        # One generator per fault, so that each one's draws do not depend on the others' timing.
        self.rng = random.Random(seed)
        self._garbage_rng = random.Random(seed + 1)
        self.counts: Counter[str] = Counter()
        self.noise = next((f for f in faults if isinstance(f, LineNoise)), LineNoise())
        dup = next((f for f in faults if isinstance(f, Duplicates)), None)
        self.dup_prob = dup.prob if dup else 0.0
        self._decoder = FrameDecoder(on_error=self._bad_frame)
        self._last_acked: bytes | None = None
        # (simulated time queued, bytes): the times let the line be modelled in simulated time.
        self._acks: deque[tuple[float, bytes]] = deque()
        self._frames: deque[tuple[float, bytes]] = deque()
        self._wake = asyncio.Event()
        self._line_free = 0.0
        """Simulated time at which the bytes written so far have left the line (the writer's pace)."""
        self._model_free = 0.0
        self._line_starts: deque[float] = deque()
        """The line in simulated time: when each frame still queued gets its turn."""
        self._port: Port | None = None
        self._writer: asyncio.Task[None] | None = None
        self._garbage: asyncio.Task[None] | None = None

    # -- lifecycle ------------------------------------------------------------------------

    def start(self) -> None:
        loop = asyncio.get_running_loop()
        self._writer = loop.create_task(self._write_loop(), name="sim-uart-writer")
        if self.noise.garbage_per_s > 0:
            self._garbage = loop.create_task(self._garbage_loop(), name="sim-uart-garbage")

    async def close(self) -> None:
        tasks = [t for t in (self._writer, self._garbage) if t is not None]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        self._writer = self._garbage = None

    def attach(self, port: Port) -> None:
        """A host is connected: start afresh (a new open of the port)."""
        self._port = port
        self._decoder.reset()
        self._last_acked = None
        self._wake.set()

    def detach(self) -> None:
        """The line is gone (unplugged, or the TCP client left): queued frames are lost."""
        self._port = None
        self.counts["dropped_unplugged"] += len(self._frames) + len(self._acks)
        self._frames.clear()
        self._acks.clear()
        self._line_starts.clear()
        self._model_free = 0.0  # the lost frames no longer occupy the line after a re-plug

    @property
    def attached(self) -> bool:
        return self._port is not None

    def counters(self) -> dict[str, int]:
        out = dict(self.counts)
        out["decoder_resyncs"] = self._decoder.stats.resyncs
        return out

    # -- host -> relay --------------------------------------------------------------------

    def feed(self, data: bytes) -> None:
        """Bytes from the host, as they arrive."""
        self.counts["bytes_in"] += len(data)
        if self.noise.corrupt_rx_prob and data and self.rng.random() < self.noise.corrupt_rx_prob:
            k = self.rng.randrange(len(data))
            data = data[:k] + bytes([data[k] ^ (1 << self.rng.randrange(8))]) + data[k + 1 :]
            self.counts["corrupted_rx"] += 1
        for frame in self._decoder.feed(data):
            if not isinstance(frame, HostFrame):
                self.counts["unexpected_frames"] += 1
                continue
            body = frame.body()
            self._queue_ack(frame.seq)
            if body == self._last_acked:
                self.counts["repeats"] += 1
                continue
            self._last_acked = body
            self.counts["host_frames"] += 1
            # The frame is whole only once its last byte has crossed the line at the baud rate.
            delay = serial_time_s(len(encode_frame(frame)), self.baudrate)
            self.clock.call_at(self.clock.now() + delay, self.deliver, frame.packet)

    def _bad_frame(self, err: FrameError, raw: bytes) -> None:
        del raw
        self.counts["bad_frames"] += 1
        self.counts[f"bad_{err.reason}"] += 1

    # -- relay -> host --------------------------------------------------------------------

    def _queue_ack(self, seq: int) -> None:
        if self._port is None:
            return
        wire = encode_frame(AckFrame(seq=seq))
        self._acks.append((self.clock.now(), wire))
        self._occupy(self.clock.now(), len(wire))
        self.counts["acks_sent"] += 1
        self._wake.set()

    def send(self, packet: AmPacket, at: float | None = None) -> None:
        """Queue a packet for the host (BaseStation-style bounded queue; overflow is dropped).

        ``at``: the simulated time it reaches the UART (default now; see ``air.Timeline.now``).
        """
        queued = self.clock.now() if at is None else at
        if self._port is None:
            self.counts["dropped_unplugged"] += 1
            return
        copies = 2 if self.dup_prob and self.rng.random() < self.dup_prob else 1
        self.counts["duplicated"] += copies - 1
        for _ in range(copies):
            if self._backlog(queued) >= self.queue_limit:
                self.counts["dropped_queue_full"] += 1
                return
            wire = encode_frame(MoteFrame(packet=packet))
            if self.noise.corrupt_prob and self.rng.random() < self.noise.corrupt_prob:
                wire = self._corrupt(wire)
            self._frames.append((queued, wire))
            self._occupy(queued, len(wire))
        self._wake.set()

    def _backlog(self, now: float) -> int:
        """Frames still waiting for the line at simulated time ``now``.

        Kept in simulated time (each accepted frame's turn on the line, from when it was
        queued), not by what the writer has got round to: frames whose turn has come would be
        gone in a real relay, however late this event loop runs.
        """
        while self._line_starts and self._line_starts[0] <= now:
            self._line_starts.popleft()
        return len(self._line_starts)

    def _occupy(self, queued: float, n_bytes: int) -> None:
        start = max(self._model_free, queued)
        self._model_free = start + serial_time_s(n_bytes, self.baudrate)
        self._line_starts.append(start)

    def _corrupt(self, wire: bytes) -> bytes:
        k = self.rng.randrange(1, len(wire) - 1)
        flipped = wire[k] ^ (1 << self.rng.randrange(8))
        self.counts["corrupted"] += 1
        return wire[:k] + bytes([flipped]) + wire[k + 1 :]

    async def _write_loop(self) -> None:
        """Frames leave one after another at the baud rate, in simulated time.

        The line is modelled by when it is next free; every frame whose turn has come is
        written at once, so a loop running late (high time scales, a loaded machine) catches
        up in one write instead of falling further behind frame by frame.
        """
        while True:
            if not (self._acks or self._frames):
                self._wake.clear()
                await self._wake.wait()
                continue
            now = self.clock.now()
            if self._line_free > now:
                await self.clock.sleep_until(self._line_free)
                continue
            t = max(self._line_free, now)
            batch = bytearray()
            frames = 0
            while (self._acks or self._frames) and t <= now:
                _, data = self._acks.popleft() if self._acks else self._frames.popleft()
                batch += data
                frames += 1
                t += serial_time_s(len(data), self.baudrate)
            self._line_free = t
            port = self._port
            if port is None:
                continue
            try:
                await port.write(bytes(batch))
            except OSError as err:
                self.counts["write_errors"] += 1
                log.debug("simulated relay: write failed: %s", err)
                continue
            self.counts["frames_out"] += frames
            self.counts["bytes_out"] += len(batch)

    async def _garbage_loop(self) -> None:
        rate = self.noise.garbage_per_s
        while True:
            rng = self._garbage_rng
            await self.clock.sleep(-math.log(1.0 - rng.random()) / rate)
            if self._port is None:
                continue
            n = rng.randint(1, self.noise.garbage_bytes)
            self._frames.append((self.clock.now(), bytes(rng.randrange(256) for _ in range(n))))
            self._occupy(self.clock.now(), n)
            self.counts["garbage_bursts"] += 1
            self._wake.set()
