"""Time on the wire and in the air: serial bytes, CC1000 airtime, and the simulated clock.

All durations are simulated seconds. ``SimClock`` maps them to the event loop's wall clock by a
time scale (simulated seconds per wall second), so a test can run a round 20x faster than real
time while every delay keeps its real proportion.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

SERIAL_BITS_PER_BYTE = 10
"""8N1: a start bit, eight data bits, a stop bit."""

CC1000_BAUD = 38_400
"""CC1000 chip rate on mica2; Manchester coding halves it to the data rate below."""
CC1000_BITRATE = CC1000_BAUD / 2
"""About 19.2 kbit/s of data."""
CC1000_PREAMBLE_BYTES = 28
"""TinyOS 2.x CC1000 stack, full-power listening: 28 bytes of 0xAA/0x55 before the sync word."""
CC1000_SYNC_BYTES = 2
CC1000_HEADER_BYTES = 7
"""The radio's AM header: dest, src, length, group, type (as on the serial side)."""
CC1000_CRC_BYTES = 2


def serial_time_s(n_bytes: int, baudrate: int) -> float:
    """How long ``n_bytes`` take on an 8N1 serial line at ``baudrate``."""
    return n_bytes * SERIAL_BITS_PER_BYTE / baudrate


def radio_frame_bytes(payload_len: int) -> int:
    """Bytes on the air for one radio packet of this payload, preamble and sync included."""
    return CC1000_PREAMBLE_BYTES + CC1000_SYNC_BYTES + CC1000_HEADER_BYTES + payload_len + CC1000_CRC_BYTES


def airtime_s(payload_len: int) -> float:
    """CC1000 on-air time of one packet with ``payload_len`` payload bytes."""
    return radio_frame_bytes(payload_len) * 8 / CC1000_BITRATE


class SimClock:
    """Simulated time, running ``time_scale`` times faster than the event loop's clock.

    ``time_scale`` must be positive and finite: every simulated delay is a real (scaled) sleep,
    so concurrent motes stay ordered exactly as their simulated times say.
    """

    def __init__(self, time_scale: float = 1.0) -> None:
        if not (time_scale > 0.0 and math.isfinite(time_scale)):
            raise ValueError(f"time_scale must be positive and finite, not {time_scale!r}")
        self.time_scale = time_scale
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()

    def now(self) -> float:
        """Simulated seconds since the clock was made."""
        return (self._loop.time() - self._t0) * self.time_scale

    def wall_delay(self, sim_seconds: float) -> float:
        return max(0.0, sim_seconds) / self.time_scale

    async def sleep(self, sim_seconds: float) -> None:
        await asyncio.sleep(self.wall_delay(sim_seconds))

    async def sleep_until(self, t: float) -> None:
        """Sleep until simulated time ``t``; if it has passed already, only yield."""
        await asyncio.sleep(self.wall_delay(t - self.now()))

    def wall_time(self, t: float) -> float:
        """The event loop's time at which simulated time ``t`` comes."""
        return self._t0 + t / self.time_scale

    def call_at(self, t: float, callback: Callable[..., object], *args: object) -> asyncio.TimerHandle:
        """Run ``callback(*args)`` on the loop at simulated time ``t`` (at once if passed).

        Scheduled on the loop's absolute clock, so that events keep their simulated order
        however late the caller runs (a relative delay would carry the caller's lateness).
        """
        return self._loop.call_at(self.wall_time(t), callback, *args)
