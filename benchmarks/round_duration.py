"""A round's duration on the simulated network against the radio-airtime bound.

The bound is what the sensors themselves must spend on the air: for every active sensor, each
of its peers gets ``polls`` POLLs spaced ``max(poll_interval, POLL airtime + POLL_REPLY
airtime)`` apart (docs/protocol.md 5, SET_ACTIVE; CC1000 at 19.2 kbit/s with its preamble, from
``snapd.sim.timing``). Everything else the round costs (SET_ACTIVE and its ACK over serial and
radio, the last reports and ACTIVE_DONE, the host's processing) is overhead. The round runs the
real rotation over the real link and relay client against the simulator behind a real pty; the
duration is measured in simulated seconds, from the first SET_ACTIVE to the last ACTIVE_DONE,
so a time scale above 1 only makes the host's share look larger (a conservative figure).
Target (issue 5): duration <= 1.15x the bound.

Run: ``python -m benchmarks.round_duration [--scenario paper-exp1] [--polls 10] [--time-scale 1]``
"""

from __future__ import annotations

import argparse
import asyncio
from collections.abc import Sequence

from snapd.domain import RoundProgress, RoundState, Sample
from snapd.rounds.engine import Phase, Rotation, RotationSettings, RoundPlan
from snapd.sim import EmbeddedSimulator
from snapd.sim.sweep import POLL_PAYLOAD, REPLY_PAYLOAD
from snapd.sim.timing import airtime_s
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient


class Clock:
    """A RoundObserver that notes the simulated time the rotation starts."""

    def __init__(self, sim: EmbeddedSimulator) -> None:
        self.sim = sim
        self.rotating_at: float | None = None
        self.count = 0

    async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
        self.count += len(samples)

    def progress(self, number: int, phase: Phase, progress: RoundProgress) -> None:
        if phase is Phase.ROTATING and self.rotating_at is None:
            self.rotating_at = self.sim.now()


def airtime_bound_s(ids: Sequence[int], polls: int, poll_interval_ms: int) -> float:
    """Seconds the sweeps need on the air, however fast the host is."""
    spacing = max(poll_interval_ms / 1000.0, airtime_s(POLL_PAYLOAD) + airtime_s(REPLY_PAYLOAD))
    peers = max(ids) - min(ids)  # each sensor polls every other id in first..last
    return len(ids) * peers * polls * spacing


async def measure(scenario: str, polls: int, time_scale: float, seed: int) -> tuple[float, float, int]:
    sim = await EmbeddedSimulator.start(scenario, seed=seed, time_scale=time_scale)
    link = SerialLink(sim.device_path)
    relay = RelayClient(link)
    settings = RotationSettings(sweep_time_scale=1.0 / time_scale)
    try:
        await relay.start()
        await link.start()
        await link.wait_up(10.0)
        rotation = Rotation(relay, link, settings)
        await rotation.discover()
        clock = Clock(sim)
        outcome = await rotation.run_round(1, RoundPlan(polls=polls, give_up=0), clock)
        ended = sim.now()
        if outcome.state is not RoundState.COMPLETE or clock.rotating_at is None:
            raise SystemExit(f"the round did not complete: {outcome.state} {outcome.detail}")
        ids = sorted(n.id for n in rotation.nodes.values() if n.eligible)
        return ended - clock.rotating_at, airtime_bound_s(ids, polls, settings.poll_interval_ms), clock.count
    finally:
        await relay.stop()
        await link.stop()
        await sim.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-exp1")
    parser.add_argument("--polls", type=int, default=10)
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    duration, bound, samples = asyncio.run(measure(args.scenario, args.polls, args.time_scale, args.seed))
    print(f"scenario {args.scenario}, polls {args.polls}, time scale {args.time_scale:g}: {samples} samples")
    print(f"round {duration:.3f} s (simulated), airtime bound {bound:.3f} s, ratio {duration / bound:.4f}")
    print(f"target <= 1.15: {'met' if duration / bound <= 1.15 else 'NOT met'}")


if __name__ == "__main__":
    main()
