"""One emulated mote's state (the relay is one of them), shared by the air and the network."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass

from snapd.sim.scenario import NodeSpec
from snapd.wire import messages as m

POWER_UP_INTERVAL_MS = 100
POWER_UP_TIMEOUT_MS = 50


@dataclass
class Sweep:
    """A running sweep: its command and the task that runs it."""

    command: m.SetActive
    task: asyncio.Task[None]


@dataclass
class Mote:
    """One sensor's state; the relay is one of them."""

    spec: NodeSpec
    index: int
    channel: int
    """The channel the mote is tuned to now."""
    tx_power: int
    poll_interval_ms: int = POWER_UP_INTERVAL_MS
    reply_timeout_ms: int = POWER_UP_TIMEOUT_MS
    sweep: Sweep | None = None
    last_command: m.SetActive | None = None
    last_done: m.ActiveDone | None = None
    home: int = 1
    """Its home channel (docs/protocol.md 7.1): where it powers up and comes back to."""
    heard_at: float = 0.0
    """Simulated time it last heard a frame of its network (the quiet rule)."""
    lease_at: float = 0.0
    """Simulated time of the last CONFIGURE that named the channel it is on (the lease)."""
    away_epoch: int = 0
    """Bumped at every retune: a pending away check of an older epoch is void."""
    retune_at: float = -1.0
    """The relay: until this time it is still on its old channel (SWITCH_MS after a retune order)."""

    @property
    def fw_version(self) -> int:
        return self.spec.protocol

    @property
    def away(self) -> bool:
        return self.channel != self.home
