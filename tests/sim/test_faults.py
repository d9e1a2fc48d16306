"""Every fault a scenario can inject does what it says, seen from the host side of a real pty."""

from __future__ import annotations

import asyncio
import os
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import pytest

from snapd.sim import EmbeddedSimulator
from snapd.sim.probe import Heard, SimHost
from snapd.wire import frames
from snapd.wire import messages as m
from tests.timeouts import scaled

SCALE = 50.0
BCAST = frames.BROADCAST

TEMPLATE = """
[scenario]
name = "square"
relay = 1
rssi_kind = "dbm"
seed = 3

[radio]
p0_dbm = -45.0
n_p = 2.0
sensitivity_dbm = -98.0

[[nodes]]
id = 1
x = 0.0
y = 0.0

[[nodes]]
id = 2
x = 4.0
y = 0.0

[[nodes]]
id = 3
x = 4.0
y = 4.0

[[nodes]]
id = 4
x = 0.0
y = 4.0

{faults}

[calibration]
a = -20.0
c = -45.0
"""

Rig = Callable[..., Awaitable[tuple[EmbeddedSimulator, SimHost]]]


@pytest.fixture
async def start(tmp_path: Path) -> AsyncIterator[Rig]:
    opened: list[tuple[EmbeddedSimulator, SimHost]] = []

    async def make(
        faults: str, scenario: str | None = None, scale: float = SCALE
    ) -> tuple[EmbeddedSimulator, SimHost]:
        path = tmp_path / "square.toml"
        path.write_text(TEMPLATE.format(faults=faults), encoding="utf-8")
        sim = await EmbeddedSimulator.start(
            scenario or str(path), seed=2, time_scale=scale, link_dir=tmp_path / "dev"
        )
        host = await SimHost(sim.device_path).open()
        opened.append((sim, host))
        return sim, host

    yield make
    for sim, host in opened:
        host.close()
        await sim.close()


def link_target(path: str) -> str | None:
    """Where the symlink points, or None if there is none (as after udev removed it)."""
    try:
        return os.readlink(path)
    except FileNotFoundError:
        return None


def done_of(src: int, round_id: int) -> Callable[[Heard], bool]:
    return lambda h: isinstance(h.message, m.ActiveDone) and h.src == src and h.message.round == round_id


def exchanges(host: SimHost, src: int, round_id: int) -> list[m.Exchange]:
    return [
        e
        for h in host.of(m.RssiReport, src)
        if isinstance(h.message, m.RssiReport) and h.message.round == round_id
        for e in h.message.exchanges
    ]


async def run_sweep(
    host: SimHost, node: int, round_id: int, polls: int, give_up: int = 0, last: int = 4
) -> m.ActiveDone:
    await host.send(node, m.SetActive(round=round_id, polls=polls, first=1, last=last, give_up=give_up))
    (h,) = await host.wait_for(done_of(node, round_id), timeout_s=scaled(10))
    assert isinstance(h.message, m.ActiveDone)
    return h.message


async def test_a_dead_sensor_never_answers(start: Rig) -> None:
    _, host = await start('[[faults]]\nkind = "dead"\nnode = 3')
    await host.send(BCAST, m.Discover(nonce=1, backoff_ms=100))
    await host.send(3, m.SetPassive(0))
    done = await run_sweep(host, 2, 1, polls=5, give_up=2)
    assert {h.src for h in host.of(m.Announce)} == {1, 2, 4}
    assert not host.of(m.Ack, 3)
    assert 3 not in {e.peer for e in exchanges(host, 2, 1)}
    assert done.polls_sent == 2 * 5 + 2


async def test_a_sensor_that_dies_mid_round(start: Rig) -> None:
    # Node 2's sweep of 3 peers x 20 polls takes 6 s of simulated time; node 4 dies 3 s in.
    sim, host = await start("")
    await host.send(2, m.SetActive(round=2, polls=20, first=1, last=4, give_up=0))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 2, timeout_s=scaled(5))
    sim.network.kill(4, at_s=sim.now() + 3.0)
    (h,) = await host.wait_for(done_of(2, 2), timeout_s=scaled(10))
    got = exchanges(host, 2, 2)
    assert {e.peer for e in got if e.peer != 4} == {1, 3}
    assert len([e for e in got if e.peer == 4]) < 20
    assert isinstance(h.message, m.ActiveDone)
    assert h.message.replies == len(got)


async def test_an_active_sensor_that_dies_sends_nothing_more(start: Rig) -> None:
    sim, host = await start("")
    await host.send(3, m.SetActive(round=3, polls=30, first=1, last=4, give_up=0))
    await host.wait_for(lambda h: isinstance(h.message, m.RssiReport) and h.src == 3, timeout_s=scaled(5))
    sim.network.kill(3)
    # Reports that fell due before the death may still go out (a lagging loop sends them late);
    # after that, nothing: the count stands still, and no ACTIVE_DONE ever comes.
    await host.quiet(2.0 / SCALE)
    sent = sim.counters()["reports_sent"]
    await host.quiet(10.0 / SCALE)
    assert sim.counters()["reports_sent"] == sent
    assert len(host.of(m.RssiReport, 3)) <= sent
    assert not host.of(m.ActiveDone, 3)


async def test_a_scheduled_death(start: Rig) -> None:
    sim, host = await start('[[faults]]\nkind = "dies"\nnode = 4\nat_s = 0.5')
    await host.quiet(1.0 / SCALE)
    await host.send(BCAST, m.Discover(nonce=2, backoff_ms=50))
    await host.wait_for(lambda h: isinstance(h.message, m.Announce), timeout_s=scaled(5), count=3)
    await host.quiet(0.2 / SCALE * 10)
    assert {h.src for h in host.of(m.Announce)} == {1, 2, 3}
    assert not sim.network.alive(3)


async def test_radio_loss_drops_the_fraction_asked_for(start: Rig) -> None:
    _, host = await start('[[faults]]\nkind = "radio_loss"\nprob = 0.3\nburst = 3.0')
    done = await run_sweep(host, 1, 4, polls=100)
    assert done.polls_sent == 300
    assert done.replies / done.polls_sent == pytest.approx(0.7, abs=0.1)
    assert done.replies == len(exchanges(host, 1, 4))


async def test_radio_loss_of_one_sensor(start: Rig) -> None:
    _, host = await start('[[faults]]\nkind = "radio_loss"\nprob = 0.5\nnode = 4')
    done = await run_sweep(host, 1, 5, polls=60)
    by_peer = {p: len([e for e in exchanges(host, 1, 5) if e.peer == p]) for p in (2, 3, 4)}
    assert by_peer[2] == by_peer[3] == 60
    assert 15 <= by_peer[4] <= 45
    assert done.replies == sum(by_peer.values())


async def test_line_noise_garbage_and_corrupted_frames_reach_the_host(start: Rig) -> None:
    sim, host = await start(
        '[[faults]]\nkind = "line_noise"\ngarbage_per_s = 20.0\ngarbage_bytes = 12\ncorrupt_prob = 0.2'
    )
    cmd = m.SetActive(round=6, polls=40, first=1, last=4, give_up=0)
    await host.send(2, cmd)
    for _ in range(10):
        # A corrupted ACTIVE_DONE is lost: the identical SET_ACTIVE gets it again (docs/protocol.md 6).
        try:
            await host.wait_for(done_of(2, 6), timeout_s=scaled(20 / SCALE * 3))
            break
        except TimeoutError:
            await host.send(2, cmd)
    else:
        pytest.fail("no ACTIVE_DONE through the noise")
    stats = host.decoder.stats
    assert stats.bytes_dropped > 0
    assert stats.dropped.get("bad_crc", 0) + stats.dropped.get("too_short", 0) > 0
    counters = sim.counters()
    assert counters["garbage_bursts"] > 0
    assert counters["corrupted"] > 0
    # Corrupted reports are lost: the host sees gaps in report_seq, ACTIVE_DONE says how many.
    seqs = [h.message.report_seq for h in host.of(m.RssiReport, 2) if isinstance(h.message, m.RssiReport)]
    assert len(seqs) < 40
    assert seqs == sorted(seqs)


async def test_corruption_from_the_host_costs_resends(start: Rig) -> None:
    sim, host = await start('[[faults]]\nkind = "line_noise"\ncorrupt_rx_prob = 0.5')
    writes = [await host.send(2, m.SetPassive(0), ack_timeout_s=0.05) for _ in range(20)]
    assert max(writes) > 1
    assert sim.counters()["corrupted_rx"] > 0


async def test_duplicate_frames(start: Rig) -> None:
    _, host = await start('[[faults]]\nkind = "duplicates"\nprob = 1.0')
    await host.send(3, m.SetPassive(0))
    heard = await host.wait_for(
        lambda h: isinstance(h.message, m.Ack) and h.src == 3, timeout_s=scaled(5), count=2
    )
    assert heard[0] == heard[1]


async def test_unplug_and_plug_back_like_udev(start: Rig) -> None:
    sim, host = await start("")
    first_target = link_target(sim.device_path)
    sim.unplug()
    assert not sim.plugged
    assert link_target(sim.device_path) is None
    await asyncio.wait_for(host.eof_event.wait(), scaled(5))
    host.close()
    await sim.plug()
    # A new pty (the kernel may hand out the same number again; a by-id link would not care).
    target = link_target(sim.device_path)
    assert target is not None
    assert target.startswith("/dev/pts/")
    assert first_target is not None
    again = await SimHost(sim.device_path).open()
    try:
        await again.send(2, m.SetPassive(0))
        await again.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 2, timeout_s=scaled(5))
    finally:
        again.close()
    assert sim.counters()["unplugs"] == 1


async def test_a_scheduled_unplug_comes_back(start: Rig) -> None:
    sim, host = await start('[[faults]]\nkind = "unplug"\nat_s = 0.5\nfor_s = 1.0')
    await asyncio.wait_for(host.eof_event.wait(), scaled(5))
    host.close()
    async with asyncio.timeout(scaled(5)):
        while not sim.plugged:  # noqa: ASYNC110 - the simulator's own timer plugs it back
            await asyncio.sleep(0.005)
    again = await SimHost(sim.device_path).open()
    try:
        await again.send(4, m.SetPassive(0))
        await again.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 4, timeout_s=scaled(5))
    finally:
        again.close()


async def test_moving_sensors_move_and_their_links_follow(start: Rig) -> None:
    # mobile: sensor 6 walks from (4, 6) to (4, 1) in 300 s, towards sensor 1 at the origin.
    sim, host = await start("", scenario="mobile", scale=1000.0)
    start_pos = sim.truth()[6]
    await run_sweep(host, 1, 7, polls=20, last=6)
    near_start = [e.rssi_at_active for e in exchanges(host, 1, 7) if e.peer == 6]
    await asyncio.sleep(max(0.0, (280.0 - sim.now()) / 1000.0))
    await run_sweep(host, 1, 8, polls=20, last=6)
    near_end = [e.rssi_at_active for e in exchanges(host, 1, 8) if e.peer == 6]
    end_pos = sim.truth()[6]
    assert start_pos[1] - end_pos[1] > 4.0
    assert sum(near_end) / len(near_end) - sum(near_start) / len(near_start) > 2.5


async def test_unplugging_while_the_host_reads_nothing_frees_the_writer(tmp_path: Path) -> None:
    # A host that opened the port and stopped reading: the pty fills up and the relay's writer
    # waits for room. Unplugged then, the writer must give up that wait, or nothing would ever
    # be written to the next pty.
    sim = await EmbeddedSimulator.start("paper-exp1", seed=1, time_scale=1000.0, link_dir=tmp_path)
    try:
        fd = os.open(sim.device_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            cmd = m.to_packet(m.SetActive(round=5, polls=3000, first=1, last=5, give_up=0), dest=1, src=0)
            os.write(fd, frames.encode_frame(frames.HostFrame(seq=1, packet=cmd)))
            await asyncio.sleep(1.5)  # 1500 s of simulated time: far more reports than a pty holds
            assert sim.counters().get("frames_out", 0) > 0
        finally:
            os.close(fd)
        sim.unplug()
        await sim.plug()
        host = await SimHost(sim.device_path).open()
        try:
            await host.send(3, m.SetPassive(0))
            await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 3, timeout_s=scaled(5))
        finally:
            host.close()
    finally:
        await sim.close()
