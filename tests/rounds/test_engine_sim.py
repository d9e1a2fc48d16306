"""The round engine against the simulated network over a real pty (the whole wire path is real)."""

from __future__ import annotations

import dataclasses
import random
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass

import pytest

from snapd.domain import RoundProgress, RoundState, Sample
from snapd.rounds.engine import Phase, Rotation, RotationSettings, RoundPlan
from snapd.sim import EmbeddedSimulator, Scenario, load_scenario
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.harness import wait_until
from tests.timeouts import scaled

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


def _mixed_lab() -> Scenario:
    """lab-2g4 with sensor 4 left at protocol version 1."""
    sc = load_scenario("lab-2g4")
    return dataclasses.replace(
        sc, nodes=tuple(dataclasses.replace(n, protocol=1) if n.id == 4 else n for n in sc.nodes)
    )


def _tuned(sim_rig: SimRig) -> dict[int, int]:
    return {mo.spec.id: mo.channel for mo in sim_rig.sim.network.motes}


@pytest.mark.parametrize("sim_rig", [_mixed_lab()], indirect=True)
async def test_a_round_over_three_channels_measures_each_and_ends_at_home(sim_rig: SimRig) -> None:
    obs = Observer()
    plan = RoundPlan(polls=2, give_up=2, channels=(26, 11, 15), wire_id=40)
    outcome = await sim_rig.rotation.run_round(3, plan, obs)
    assert outcome.state is RoundState.COMPLETE, outcome.detail
    by_channel: dict[int | None, set[tuple[int, int]]] = {}
    for _, s in obs.samples_seen:
        by_channel.setdefault(s.channel, set()).add((s.tx, s.rx))
    assert set(by_channel) == {26, 11, 15}
    # the version 1 sensor is measured on its home channel only
    assert any(4 in link for link in by_channel[26])
    assert not any(4 in link for c in (11, 15) for link in by_channel[c])
    assert len(by_channel[11]) >= 40
    # 10 turns at home, 9 on each other channel; nobody failed or was silent
    assert (outcome.progress.nodes_total, outcome.progress.nodes_done) == (28, 28)
    assert outcome.progress.failed_nodes == ()
    assert outcome.progress.silent == ()
    # each pass had its own wire round id: 40, 41, 42 (sensor 2's last sweep was the third)
    last = sim_rig.sim.network.motes[1].last_command
    assert last is not None
    assert last.round == 42
    await wait_until(lambda: set(_tuned(sim_rig).values()) == {26}, timeout_s=scaled(10))
    assert sim_rig.sim.network.counts["home_by_quiet"] == 0  # told, not by silence


@pytest.mark.parametrize("sim_rig", ["lab-2g4"], indirect=True)
async def test_a_round_stopped_on_another_channel_still_ends_at_home(sim_rig: SimRig) -> None:
    class Stopper(Observer):
        async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
            await super().samples(number, active, samples)
            if samples[0].channel == 11:
                sim_rig.rotation.request_stop()

    outcome = await sim_rig.rotation.run_round(1, RoundPlan(polls=2, give_up=2, channels=(26, 11)), Stopper())
    assert outcome.state is RoundState.STOPPED
    assert outcome.progress.channel == 11
    await wait_until(lambda: set(_tuned(sim_rig).values()) == {26}, timeout_s=scaled(10))
    assert sim_rig.sim.network.counts["home_by_quiet"] == 0
