"""Protocol version 2 in the simulated motes (docs/protocol.md section 10), through a real pty."""

from __future__ import annotations

import dataclasses
from collections.abc import AsyncIterator

import numpy as np
import pytest

from snapd.sim import EmbeddedSimulator, load_scenario
from snapd.sim.probe import Heard, SimHost
from snapd.sim.scenario import Scenario
from snapd.wire import frames
from snapd.wire import messages as m
from tests.fakes.harness import wait_until
from tests.timeouts import scaled

SCALE = 10.0
BCAST = frames.BROADCAST
HOME = 26
AWAY = 15


def mixed() -> Scenario:
    """lab-2g4 with sensor 4 left at protocol version 1."""
    sc = load_scenario("lab-2g4")
    nodes = tuple(dataclasses.replace(n, protocol=1) if n.id == 4 else n for n in sc.nodes)
    return dataclasses.replace(sc, nodes=nodes)


@pytest.fixture
async def rig() -> AsyncIterator[tuple[EmbeddedSimulator, SimHost]]:
    sim = await EmbeddedSimulator.start(mixed(), seed=3, time_scale=SCALE)
    host = await SimHost(sim.device_path).open()
    try:
        yield sim, host
    finally:
        host.close()
        await sim.close()


def configure(channel: int) -> m.Configure:
    return m.Configure(tx_power=0x80, channel=channel, poll_interval_ms=100, reply_timeout_ms=50)


def configure_acks(host: SimHost) -> dict[int, int]:
    return {
        h.src: h.message.status
        for h in host.heard
        if isinstance(h.message, m.Ack) and h.message.acked_type == m.AmType.CONFIGURE
    }


def channels(sim: EmbeddedSimulator) -> dict[int, int]:
    return {mo.spec.id: mo.channel for mo in sim.network.motes}


async def tune_away(sim: EmbeddedSimulator, host: SimHost) -> None:
    await host.send(BCAST, configure(AWAY))
    await wait_until(lambda: channels(sim) == {i: (HOME if i == 4 else AWAY) for i in range(1, 11)})
    # ACKs to a broadcast may be lost on the radio: the channels say what happened


async def test_version_2_announces_its_home_channel_and_version_1_does_not(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    _, host = rig
    await host.send(BCAST, m.Discover(nonce=7, backoff_ms=200))
    heard = await host.wait_for(lambda h: isinstance(h.message, m.Announce), timeout_s=scaled(5), count=10)
    by_src = {h.src: h.message for h in heard if isinstance(h.message, m.Announce)}
    assert by_src[4].fw_version == 1
    assert by_src[4].home_channel is None
    assert all(a.fw_version == 2 and a.home_channel == HOME for s, a in by_src.items() if s != 4)


async def test_configure_moves_version_2_only_and_a_sweep_runs_on_the_new_channel(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    sim, host = rig
    await tune_away(sim, host)
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 4, timeout_s=scaled(5))
    acks = configure_acks(host)
    assert acks[4] == m.AckStatus.BAD_ARGUMENTS  # version 1: not its own channel
    assert all(status == m.AckStatus.OK for src, status in acks.items() if src != 4)
    await host.send(2, m.SetActive(round=5, polls=3, first=1, last=10, give_up=0))
    await host.wait_for(lambda h: isinstance(h.message, m.ActiveDone) and h.src == 2, timeout_s=scaled(10))
    peers = {
        e.peer
        for h in host.of(m.RssiReport, 2)
        if isinstance(h.message, m.RssiReport)
        for e in h.message.exchanges
    }
    assert 4 not in peers
    assert len(peers) >= 6
    radio = sim.network.radio
    assert not np.allclose(radio.shadow_on(AWAY), radio.shadow)


async def test_a_node_away_from_home_comes_back_when_the_channel_goes_quiet(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    sim, host = rig
    await tune_away(sim, host)
    # 30 simulated seconds of silence are 3 s here; nothing is sent meanwhile.
    await wait_until(lambda: set(channels(sim).values()) == {HOME}, timeout_s=scaled(30))
    assert sim.network.counts["home_by_quiet"] == 9
    await host.send(3, m.SetActive(round=6, polls=2, first=1, last=10, give_up=0))  # heard at home again
    await host.wait_for(lambda h: isinstance(h.message, m.ActiveDone) and h.src == 3, timeout_s=scaled(10))


@pytest.mark.parametrize("told", ["configure_home", "set_passive_0"])
async def test_told_to_go_home_they_go_at_once(rig: tuple[EmbeddedSimulator, SimHost], told: str) -> None:
    sim, host = rig
    await tune_away(sim, host)
    before = len(host.heard)
    order = configure(HOME) if told == "configure_home" else m.SetPassive(0)
    await host.send(BCAST, order)
    await wait_until(lambda: set(channels(sim).values()) == {HOME}, timeout_s=scaled(5))
    assert sim.network.counts["home_by_quiet"] == 0
    # the ACKs that came left on the away channel (some may be lost on the air): never sensor 4's
    acked = {
        h.src
        for h in host.heard[before:]
        if isinstance(h.message, m.Ack) and h.message.acked_type == order.AM_TYPE and h.message.status == 0
    }
    assert 4 not in acked


async def test_host_frames_during_the_relays_switch_go_out_after_it(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    sim, host = rig
    await host.send(BCAST, configure(AWAY))
    # at once, within the relay's 100 ms (25 ms of wall time here): it must reach sensor 2 on 15
    await host.send(2, m.SetActive(round=9, polls=2, first=1, last=10, give_up=0))
    done: list[Heard] = await host.wait_for(
        lambda h: isinstance(h.message, m.ActiveDone) and h.src == 2, timeout_s=scaled(10)
    )
    assert done
    assert channels(sim)[2] == AWAY


async def test_the_lease_ends_a_stay_however_busy_the_channel() -> None:
    sim = await EmbeddedSimulator.start(mixed(), seed=3, time_scale=40.0)
    host = await SimHost(sim.device_path).open()
    try:
        await tune_away(sim, host)
        # at once (30 s of quiet is 0.75 s here): a sweep of 9 x 800 polls (720 s) keeps the
        # channel busy past the 600 s lease, so the quiet rule never fires
        await host.send(2, m.SetActive(round=7, polls=800, first=1, last=10, give_up=0))
        await wait_until(lambda: sim.network.counts["sweeps"] == 1, timeout_s=scaled(60))
        await wait_until(lambda: set(channels(sim).values()) == {HOME}, timeout_s=scaled(60))
        assert sim.network.counts["home_by_lease"] == 9
        assert sim.network.counts["home_by_quiet"] == 0
    finally:
        host.close()
        await sim.close()
