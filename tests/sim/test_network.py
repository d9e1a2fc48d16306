"""The motes' timing in simulated time, straight on the network (no serial line): backoffs,
broadcast ACK delays, the channel's serialization and a sweep's spacing."""

from __future__ import annotations

import asyncio
import itertools

import pytest

from snapd.sim import load_scenario
from snapd.sim.network import SimNetwork
from snapd.sim.timing import SimClock, airtime_s
from snapd.wire import frames
from snapd.wire import messages as m
from tests.timeouts import scaled

SCALE = 200.0


class Recorder:
    def __init__(self) -> None:
        self.got: list[tuple[float, m.Message, int]] = []
        self.event = asyncio.Event()

    def __call__(self, packet: frames.AmPacket, t: float) -> None:
        self.got.append((t, m.from_packet(packet), packet.src))
        self.event.set()

    async def wait(self, count: int, timeout_s: float = scaled(5.0)) -> None:
        async with asyncio.timeout(timeout_s):
            while len(self.got) < count:
                self.event.clear()
                await self.event.wait()


async def network(name: str = "paper-exp1") -> tuple[SimNetwork, Recorder]:
    rec = Recorder()
    return SimNetwork(load_scenario(name), SimClock(SCALE), rec, seed=3), rec


def host(message: m.Message, dest: int = frames.BROADCAST) -> frames.AmPacket:
    return m.to_packet(message, dest=dest, src=frames.SNAP_ADDRESS)


async def test_announces_spread_over_the_backoff_and_never_overlap_on_the_air() -> None:
    net, rec = await network()
    t0 = net.clock.now()
    with net.timeline.as_of(t0):  # the host's frame at t0 however late this line runs
        net.from_host(host(m.Discover(nonce=9, backoff_ms=2000)))
    await rec.wait(5)
    times = sorted(t - t0 for t, _, _ in rec.got)
    assert all(0.0 <= t <= 2.0 + 5 * airtime_s(8) + 0.1 for t in times)
    assert times[-1] - times[0] > 0.3  # spread by the random backoff, not a burst
    # Four of them come over the radio, one after another (CSMA); the relay's own needs no air.
    radio = sorted(t for t, _, src in rec.got if src != 1)
    assert len(radio) == 4
    assert all(b - a >= airtime_s(8) - 1e-9 for a, b in itertools.pairwise(radio))
    await net.close()


async def test_broadcast_acks_come_within_20_ms_plus_the_air_they_queue_for() -> None:
    net, rec = await network()
    t0 = net.clock.now()
    # At 200x, a process descheduled for 1 ms between two lines would move the frame 0.2 s later
    # in simulated time: the frame is handed over as an event of t0.
    with net.timeline.as_of(t0):
        net.from_host(host(m.SetPassive(0)))
    await rec.wait(5)
    times = sorted(t - t0 for t, _, _ in rec.got)
    assert all(isinstance(msg, m.Ack) for _, msg, _ in rec.got)
    one = airtime_s(4)
    # processing (1 ms) + the relay's broadcast airtime + 0..20 ms, then one ACK at a time.
    assert times[-1] <= 0.001 + airtime_s(2) + 0.020 + 0.005 + 4 * (one + 0.005)
    radio = sorted(t - t0 for t, _, src in rec.got if src != 1)
    assert all(b - a >= one - 1e-9 for a, b in itertools.pairwise(radio))
    await net.close()


async def test_a_sweep_spaces_its_polls_by_the_interval() -> None:
    net, rec = await network()
    net.from_host(host(m.SetActive(round=1, polls=10, first=1, last=5, give_up=0), dest=1))
    await rec.wait(1 + 14 + 1)  # ACK, 40 exchanges in 14 reports, ACTIVE_DONE
    t_ack = next(t for t, msg, _ in rec.got if isinstance(msg, m.Ack))
    t_done = next(t for t, msg, _ in rec.got if isinstance(msg, m.ActiveDone))
    # The relay is active: 4 peers x 10 polls, 100 ms apart (power-up settings).
    assert t_done - t_ack == pytest.approx(4.0, abs=0.05)
    assert net.sweep_time_s == pytest.approx(4.0, abs=0.01)
    await net.close()


async def test_a_draining_battery_shows_in_announce_and_raises_adc_readings() -> None:
    import dataclasses

    base = load_scenario("paper-exp1")
    nodes = tuple(dataclasses.replace(n, drain_mv_per_h=36_000.0) for n in base.nodes)  # 10 mV/s
    rec = Recorder()
    net = SimNetwork(dataclasses.replace(base, nodes=nodes), SimClock(SCALE), rec, seed=3)

    async def sweep(round_id: int) -> tuple[int, float]:
        start = len(rec.got)
        net.from_host(host(m.Discover(nonce=round_id, backoff_ms=10), dest=2))
        net.from_host(host(m.SetActive(round=round_id, polls=6, first=1, last=5, give_up=0), dest=2))
        await rec.wait(start + 1 + 1 + 8 + 1)  # ANNOUNCE, ACK, 8 reports, ACTIVE_DONE
        new = [msg for _, msg, _ in rec.got[start:]]
        battery = next(msg.battery_mv for msg in new if isinstance(msg, m.Announce))
        readings = [e.rssi_at_active for msg in new if isinstance(msg, m.RssiReport) for e in msg.exchanges]
        return battery, sum(readings) / len(readings)

    first_mv, first_adc = await sweep(1)
    await asyncio.sleep(40.0 / SCALE)  # 40 s of simulated time: 400 mV less
    second_mv, second_adc = await sweep(2)
    # 40 s of waiting plus the first sweep (24 polls, 100 ms apart) at 10 mV/s.
    assert first_mv - second_mv == pytest.approx(425, abs=60)
    # The same signals read higher on a weaker supply (V = Vbatt * ADC / 1024).
    assert second_adc / first_adc == pytest.approx(first_mv / second_mv, rel=0.05)
    await net.close()
