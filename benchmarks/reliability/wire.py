"""The simulator in this process, with a tap on its serial line: byte noise, and the samples sent.

``tap_simulator`` wraps the simulated relay's port so that every chunk it writes to the pty is
(1) decoded as sent, before any noise: every RSSI_REPORT exchange is recorded ("sent"), then
(2) corrupted byte by byte with probability ``byte_noise`` (one random bit flipped per corrupted
byte), then written; the bytes the host sends are corrupted the same way before the relay
reads them. What the tap records is what the simulator put on the line, which the daemon's
stored samples are checked against (same exchange, same RSSI values).
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from snapd.errors import SnapdError
from snapd.sim import EmbeddedSimulator
from snapd.sim.scenario import Scenario
from snapd.wire import frames, messages

ExchangeKey = tuple[int, int, int, int]
"""(wire round, active sensor, peer, seq): the identity of one exchange, as the daemon keys it."""


class _Port(Protocol):
    async def write(self, data: bytes) -> None: ...


@dataclass
class WireTap:
    """What crossed the simulated serial line (both directions), counted at the simulator."""

    byte_noise: float = 0.0
    rng: random.Random = field(default_factory=lambda: random.Random(0))
    sent: dict[ExchangeKey, tuple[int, int]] = field(default_factory=dict)
    """Every exchange the relay wrote to the host: (rssi_at_active, rssi_at_peer)."""
    bytes_out: int = 0
    bytes_in: int = 0
    corrupted_bytes: int = 0
    reports_sent: int = 0

    @property
    def samples_sent(self) -> int:
        """Two samples per exchange (both directions), as the daemon stores them."""
        return 2 * len(self.sent)

    def corrupt(self, data: bytes) -> bytes:
        if self.byte_noise <= 0.0 or not data:
            return data
        out = bytearray(data)
        rng = self.rng
        for k in range(len(out)):
            if rng.random() < self.byte_noise:
                out[k] ^= 1 << rng.randrange(8)
                self.corrupted_bytes += 1
        return bytes(out)

    def record(self, clean: bytes) -> None:
        """Decode one chunk as the relay sent it (each write is whole frames) and note its exchanges."""
        self.bytes_out += len(clean)
        for frame in frames.FrameDecoder().feed(clean):
            if not isinstance(frame, frames.MoteFrame):
                continue
            try:
                message = messages.from_packet(frame.packet)
            except (SnapdError, ValueError):  # MessageError is a ValueError
                continue
            if isinstance(message, messages.RssiReport):
                self.reports_sent += 1
                for ex in message.exchanges:
                    key = (message.round, frame.packet.src, ex.peer, ex.seq)
                    self.sent[key] = (ex.rssi_at_active, ex.rssi_at_peer)

    def sent_samples(self) -> dict[tuple[int, int, int, int, int], float]:
        """{(wire round, active, tx, rx, seq): rssi} for both directions of every sent exchange."""
        out: dict[tuple[int, int, int, int, int], float] = {}
        for (rnd, active, peer, seq), (at_active, at_peer) in self.sent.items():
            out[(rnd, active, peer, active, seq)] = float(at_active)
            out[(rnd, active, active, peer, seq)] = float(at_peer)
        return out


class _TapPort:
    def __init__(self, port: _Port, tap: WireTap) -> None:
        self._port = port
        self._tap = tap

    async def write(self, data: bytes) -> None:
        # Recorded only once written: a write that fails (unplugged) sent nothing.
        await self._port.write(self._tap.corrupt(data))
        self._tap.record(data)


async def tap_simulator(
    scenario: str | Scenario,
    *,
    link_dir: Path,
    seed: int,
    time_scale: float = 20.0,
    byte_noise: float = 0.0,
) -> tuple[EmbeddedSimulator, WireTap]:
    """A started simulator whose line goes through a ``WireTap`` (noise seeded from ``seed``)."""
    sim = await EmbeddedSimulator.start(scenario, seed=seed, time_scale=time_scale, link_dir=link_dir)
    tap = WireTap(byte_noise=byte_noise, rng=random.Random(seed))
    uart = sim.core.uart
    attach: Callable[[_Port], None] = uart.attach
    feed: Callable[[bytes], None] = uart.feed

    def feed_noisy(data: bytes) -> None:
        tap.bytes_in += len(data)
        feed(tap.corrupt(data))

    # Instance attributes shadow the methods: every later plug() attaches a tapped port.
    setattr(uart, "attach", lambda port: attach(_TapPort(port, tap)))  # noqa: B010
    setattr(uart, "feed", feed_noisy)  # noqa: B010
    # Re-plug once (before any host opened it) so that the current port is tapped too.
    sim.unplug()
    await sim.plug()
    return sim, tap
