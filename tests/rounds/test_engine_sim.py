"""The round engine against the simulated network over a real pty (the whole wire path is real)."""

from __future__ import annotations

import random
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass

import pytest

from snapd.domain import RoundProgress, RoundState, Sample
from snapd.rounds.engine import Phase, Rotation, RotationSettings, RoundPlan
from snapd.sim import EmbeddedSimulator
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient

TIME_SCALE = 20.0


class Observer:
    def __init__(self) -> None:
        self.samples_seen: list[tuple[int, Sample]] = []
        self.phases: list[Phase] = []

    async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
        self.samples_seen.extend((active, s) for s in samples)

    def progress(self, number: int, phase: Phase, progress: RoundProgress) -> None:
        self.phases.append(phase)


@dataclass
class SimRig:
    sim: EmbeddedSimulator
    link: SerialLink
    relay: RelayClient
    rotation: Rotation


@pytest.fixture
async def sim_rig(request: pytest.FixtureRequest) -> AsyncIterator[SimRig]:
    scenario = getattr(request, "param", "paper-exp1")
    sim = await EmbeddedSimulator.start(scenario, seed=5, time_scale=TIME_SCALE)
    link = SerialLink(sim.device_path, ack_timeout_s=0.1, reconnect_min_s=0.05, rng=random.Random(1))
    relay = RelayClient(link, answer_timeout_s=0.3, broadcast_window_s=0.15, rng=random.Random(2))
    settings = RotationSettings(
        poll_interval_ms=100,
        reply_timeout_ms=50,
        discover_window_s=0.2,
        discover_backoff_ms=1000,
        configure_window_s=0.15,
        ack_timeout_s=0.3,
        done_margin_s=1.0,
        sweep_time_scale=1.0 / TIME_SCALE,
        max_retries=2,
        link_wait_s=3.0,
    )
    await relay.start()
    await link.start()
    try:
        await link.wait_up(5.0)
        yield SimRig(sim, link, relay, Rotation(relay, link, settings))
    finally:
        await relay.stop()
        await link.stop()
        await sim.close()


async def test_a_round_over_the_simulator_measures_every_link(sim_rig: SimRig) -> None:
    obs = Observer()
    outcome = await sim_rig.rotation.run_round(1, RoundPlan(polls=4, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE, outcome.detail
    assert outcome.progress.nodes_done == outcome.progress.nodes_total == 5
    links = {(s.tx, s.rx) for _, s in obs.samples_seen}
    assert links == {(a, b) for a in range(1, 6) for b in range(1, 6) if a != b}
    assert {s.kind for _, s in obs.samples_seen} == {"adc"}
    exchanges = [(active, s.tx, s.rx, s.seq) for active, s in obs.samples_seen]
    assert len(exchanges) == len(set(exchanges))
    assert sim_rig.relay.pending_waiters == 0


@pytest.mark.parametrize("sim_rig", ["lab-2g4"], indirect=True)
async def test_version_2_sensors_take_part_in_a_round_on_their_home_channel(sim_rig: SimRig) -> None:
    await sim_rig.rotation.discover()
    nodes = sim_rig.rotation.nodes
    assert len(nodes) == 10
    assert all(n.eligible and n.channels and n.home_channel == 26 for n in nodes.values())
    outcome = await sim_rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer())
    assert outcome.state is RoundState.COMPLETE, outcome.detail
    assert outcome.progress.nodes_done == 10
    assert sim_rig.sim.network.counts["retunes_away"] == 0  # a one-channel round stays home


async def test_the_relay_unplugged_mid_round_and_back(sim_rig: SimRig) -> None:
    class Unplugger(Observer):
        async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
            await super().samples(number, active, samples)
            if active == 2 and sim_rig.sim.plugged:
                sim_rig.sim.unplug()
                await sim_rig.sim.plug()

    obs = Unplugger()
    outcome = await sim_rig.rotation.run_round(1, RoundPlan(polls=4, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE, outcome.detail
    assert sim_rig.rotation.counters["link_waits"] >= 1
    assert outcome.progress.failed_nodes == ()
    exchanges = [(active, s.tx, s.rx, s.seq) for active, s in obs.samples_seen]
    assert len(exchanges) == len(set(exchanges))
