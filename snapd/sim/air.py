"""The simulated timeline and the air between motes: when things happen, and which frames arrive.

``Timeline`` schedules callbacks at simulated times on the event loop and knows the simulated
time of the event being handled. ``Air`` is the one shared radio channel: CSMA, link-layer
resends, the radio model's reception of each frame and the radio-loss faults.
"""

from __future__ import annotations

import asyncio
import contextlib
import random
from collections import Counter
from collections.abc import Callable, Iterator

import numpy as np

from snapd.sim.mote import Mote
from snapd.sim.radio import BoolArray, BurstLoss, FloatArray, IntArray, RadioChannel, pa_output_dbm
from snapd.sim.scenario import Timing
from snapd.sim.timing import SimClock, airtime_s
from snapd.wire import AmPacket


class Timeline:
    """Callbacks at simulated times; every one is cancelled by ``close()``."""

    def __init__(self, clock: SimClock) -> None:
        self.clock = clock
        self._timers: set[asyncio.TimerHandle] = set()
        self._event_t: float | None = None
        self.closed = False

    def now(self) -> float:
        """Simulated time of the event being handled: when it was due, not how late it runs.

        Timers run late on a loaded machine or at a high time scale; what they do next is timed
        from when they were due, so that the simulated timeline does not depend on the lag.
        """
        return self._event_t if self._event_t is not None else self.clock.now()

    @contextlib.contextmanager
    def as_of(self, t: float) -> Iterator[None]:
        """Handle what follows as an event of simulated time ``t``."""
        outer = self._event_t
        self._event_t = t
        try:
            yield
        finally:
            self._event_t = outer

    def later(self, delay_s: float, callback: Callable[..., object], *args: object) -> None:
        self.at(self.now() + delay_s, callback, *args)

    def at(self, t: float, callback: Callable[..., object], *args: object) -> None:
        """Run ``callback(*args)`` at simulated time ``t`` (as an event of that time)."""
        if self.closed:
            return
        handle: asyncio.TimerHandle

        def fire() -> None:
            self._timers.discard(handle)
            with self.as_of(t):
                callback(*args)

        handle = self.clock.call_at(t, fire)
        self._timers.add(handle)

    def close(self) -> None:
        self.closed = True
        for h in self._timers:
            h.cancel()
        self._timers.clear()


class Air:
    """One shared channel among the motes (version 1 is single hop: all of them hear the relay)."""

    def __init__(
        self,
        timeline: Timeline,
        radio: RadioChannel,
        timing: Timing,
        losses: list[BurstLoss],
        dead_at: FloatArray,
        rng: random.Random,
        counts: Counter[str],
    ) -> None:
        self.timeline = timeline
        self.radio = radio
        self.timing = timing
        self.losses = losses
        self.dead_at = dead_at
        """Simulated time from which each mote (by index) is dead; inf while alive."""
        self.rng = rng
        self.counts = counts
        self._free_at = 0.0

    def alive(self, index: int, t: float) -> bool:
        return bool(t < self.dead_at[index])

    def extra_loss(self, a: int, peers: IntArray, frames: int) -> BoolArray:
        """Losses of the scenario's radio-loss faults on the links a-peers, per frame."""
        lost = np.zeros((peers.size, frames), dtype=bool)
        for burst in self.losses:
            lost |= burst.step(a, peers, frames)
        return lost

    def heard(self, src: Mote, dst: Mote, t: float) -> bool:
        """Whether ``dst`` receives a frame ``src`` sends at ``t`` (the radio model, drawn once)."""
        if not (self.alive(src.index, t) and self.alive(dst.index, t)) or src.channel != dst.channel:
            return False
        b = np.array([dst.index])
        when = np.array([t])
        power = self.radio.mean_power(
            np.array([src.index]),
            b,
            src.spec.positions(when),
            dst.spec.positions(when),
            np.array([pa_output_dbm(src.tx_power)]),
            src.channel,
        )
        power = power + self.radio.fading(src.index, b, when[None, :])[0] + self.radio.noise((1,))
        ok = bool(self.radio.received(power)[0])
        if ok and self.losses:
            ok = not bool(self.extra_loss(src.index, b, 1)[0, 0])
        return ok

    def transmit(
        self,
        src: Mote,
        targets: list[Mote],
        packet: AmPacket,
        arrive: Callable[[Mote, Mote, AmPacket], None],
        *,
        unicast: bool,
    ) -> None:
        """Send ``packet`` from ``src``; ``arrive(target, src, packet)`` runs for each target that hears it.

        CSMA: the frame starts after a random backoff once the channel is free. A unicast frame
        is resent up to ``mac_retries`` times until its link-layer ACK comes back; a broadcast
        is sent once.
        """
        now = self.timeline.now()
        start = max(now + self.rng.uniform(0.0, self.timing.mac_backoff_ms / 1000.0), self._free_at)
        air = airtime_s(len(packet.payload))
        ack = airtime_s(0)
        attempts = 1 + (self.timing.mac_retries if unicast else 0)
        end = start + air
        for target in targets:
            for attempt in range(attempts):
                t = start + attempt * (air + ack)
                if self.heard(src, target, t):
                    end = max(end, t + air)
                    self.timeline.at(t + air, arrive, target, src, packet)
                    break
                self.counts["radio_lost"] += 1
                end = max(end, t + air + ack)
        self._free_at = end
