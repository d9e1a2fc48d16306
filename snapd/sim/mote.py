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
    tx_power: int
    poll_interval_ms: int = POWER_UP_INTERVAL_MS
    reply_timeout_ms: int = POWER_UP_TIMEOUT_MS
    sweep: Sweep | None = None
    last_command: m.SetActive | None = None
    last_done: m.ActiveDone | None = None
