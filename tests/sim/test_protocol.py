"""docs/protocol.md conformance of the simulated motes, through a real pty with the project's codec."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable

import pytest

from snapd.sim import EmbeddedSimulator
from snapd.sim.probe import Heard, SimHost
from snapd.wire import frames
from snapd.wire import messages as m
from tests.timeouts import scaled

SCALE = 50.0
BCAST = frames.BROADCAST


@pytest.fixture
async def rig() -> AsyncIterator[tuple[EmbeddedSimulator, SimHost]]:
    sim = await EmbeddedSimulator.start("paper-exp1", seed=7, time_scale=SCALE)
    host = await SimHost(sim.device_path).open()
    try:
        yield sim, host
    finally:
        host.close()
        await sim.close()


def acks(host: SimHost, acked: m.AmType, src: int | None = None) -> list[m.Ack]:
    return [
        h.message
        for h in host.of(m.Ack, src)
        if isinstance(h.message, m.Ack) and h.message.acked_type == acked
    ]


def is_done(src: int, round_id: int) -> Callable[[Heard], bool]:
    def match(h: Heard) -> bool:
        return isinstance(h.message, m.ActiveDone) and h.src == src and h.message.round == round_id

    return match


def reports(host: SimHost, src: int, round_id: int) -> list[m.RssiReport]:
    return [
        h.message
        for h in host.of(m.RssiReport, src)
        if isinstance(h.message, m.RssiReport) and h.message.round == round_id
    ]


async def sweep(host: SimHost, node: int, cmd: m.SetActive) -> m.ActiveDone:
    """Send the command and wait for a new ACTIVE_DONE of its round."""
    match = is_done(node, cmd.round)
    before = len([h for h in host.heard if match(h)])
    await host.send(node, cmd)
    heard = await host.wait_for(match, timeout_s=scaled(10), count=before + 1)
    done = heard[-1].message
    assert isinstance(done, m.ActiveDone)
    return done


async def test_discover_gets_one_announce_per_sensor(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    sim, host = rig
    await host.send(BCAST, m.Discover(nonce=0xBEEF, backoff_ms=300))
    heard = await host.wait_for(lambda h: isinstance(h.message, m.Announce), timeout_s=scaled(5), count=5)
    by_src = {h.src: h.message for h in heard}
    assert set(by_src) == {1, 2, 3, 4, 5}
    for src, a in by_src.items():
        assert isinstance(a, m.Announce)
        assert (a.nonce, a.fw_version, a.rssi_kind) == (0xBEEF, 1, int(m.RssiKind.ADC))
        assert a.battery_mv == sim.scenario.node(src).battery_mv
        assert a.is_relay == (src == 1)


async def test_a_unicast_discover_and_a_short_one(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    await host.send(3, m.Discover(nonce=1, backoff_ms=50))
    await host.wait_for(lambda h: isinstance(h.message, m.Announce), timeout_s=scaled(5))
    # A short DISCOVER is ignored (but ACKed on the serial line like any good frame).
    host.seq += 1
    short = frames.AmPacket(
        dest=BCAST, src=0, group=frames.DEFAULT_GROUP, am_type=m.AmType.DISCOVER, payload=b"\x00"
    )
    assert await host.send_frame(frames.HostFrame(seq=host.seq, packet=short)) == 1
    await host.send(2, m.SetPassive(0))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 2, timeout_s=scaled(5))
    assert [h.src for h in host.of(m.Announce)] == [3]


async def test_configure_acks_and_its_bad_arguments(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    await host.send(BCAST, m.Configure(tx_power=0x80, channel=0, poll_interval_ms=100, reply_timeout_ms=50))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack), timeout_s=scaled(5), count=5)
    got = acks(host, m.AmType.CONFIGURE)
    assert [(a.round, a.status) for a in got] == [(0, 0)] * 5
    for bad in (
        m.Configure(tx_power=0x80, channel=0, poll_interval_ms=100, reply_timeout_ms=0),
        m.Configure(tx_power=0x80, channel=7, poll_interval_ms=100, reply_timeout_ms=50),
    ):
        await host.send(2, bad)
    await host.send(2, m.Configure(tx_power=0x80, channel=1, poll_interval_ms=100, reply_timeout_ms=50))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 2, timeout_s=scaled(5), count=4)
    assert [a.status for a in acks(host, m.AmType.CONFIGURE, 2)] == [0, 2, 2, 0]


async def test_short_payloads_of_acked_commands_get_status_2(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    for am_type in (m.AmType.CONFIGURE, m.AmType.SET_ACTIVE, m.AmType.SET_PASSIVE):
        host.seq += 1
        pkt = frames.AmPacket(dest=4, src=0, group=frames.DEFAULT_GROUP, am_type=am_type, payload=b"\x00")
        await host.send_frame(frames.HostFrame(seq=host.seq, packet=pkt))
    heard = await host.wait_for(
        lambda h: isinstance(h.message, m.Ack) and h.src == 4, timeout_s=scaled(5), count=3
    )
    acks = [h.message for h in heard if isinstance(h.message, m.Ack)]
    assert [(a.acked_type, a.status) for a in acks] == [
        (m.AmType.CONFIGURE, 2),
        (m.AmType.SET_ACTIVE, 2),
        (m.AmType.SET_PASSIVE, 2),
    ]


async def test_a_sweep_reports_every_exchange_in_numbered_batches(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    sim, host = rig
    done = await sweep(host, 2, m.SetActive(round=9, polls=7, first=1, last=5, give_up=0))
    got = reports(host, 2, 9)
    assert [r.report_seq for r in got] == list(range(len(got))), (sim.counters(), host.decoder.stats)
    assert done.reports == len(got)
    exchanges = [e for r in got for e in r.exchanges]
    assert all(1 <= len(r.exchanges) <= 3 for r in got)
    assert all(len(r.exchanges) == 3 for r in got[:-1])
    assert done.replies == len(exchanges)
    assert done.polls_sent == 4 * 7
    assert {e.peer for e in exchanges} <= {1, 3, 4, 5}
    assert len({(e.peer, e.seq) for e in exchanges}) == len(exchanges)
    assert all(0 <= e.seq < 7 for e in exchanges)
    # ADC readings: raw 10-bit values, both directions measured per exchange.
    assert all(0 <= e.rssi_at_active <= 1023 and 0 <= e.rssi_at_peer <= 1023 for e in exchanges)
    # The ACK comes first, the ACTIVE_DONE last.
    order = [h for h in host.heard if h.src == 2]
    assert isinstance(order[0].message, m.Ack)
    assert isinstance(order[-1].message, m.ActiveDone)


async def test_the_relay_itself_can_be_active(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    done = await sweep(host, 1, m.SetActive(round=3, polls=4, first=1, last=5, give_up=0))
    assert done.polls_sent == 16
    assert {e.peer for r in reports(host, 1, 3) for e in r.exchanges} == {2, 3, 4, 5}


async def test_set_active_bad_arguments(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    for cmd in (
        m.SetActive(round=0, polls=5, first=1, last=5, give_up=0),
        m.SetActive(round=4, polls=0, first=1, last=5, give_up=0),
        m.SetActive(round=4, polls=5, first=5, last=1, give_up=0),
    ):
        await host.send(3, cmd)
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 3, timeout_s=scaled(5), count=3)
    assert [a.status for a in acks(host, m.AmType.SET_ACTIVE, 3)] == [2, 2, 2]


async def test_resend_while_running_busy_and_after_done(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    _, host = rig
    cmd = m.SetActive(round=20, polls=10, first=1, last=5, give_up=0)
    await host.send(4, cmd)
    await host.send(4, cmd)  # a resend: ACK 0, the sweep goes on
    await host.send(4, m.SetActive(round=21, polls=10, first=1, last=5, give_up=0))  # busy
    (first_done,) = await host.wait_for(is_done(4, 20), timeout_s=scaled(10))
    assert [a.status for a in acks(host, m.AmType.SET_ACTIVE, 4)] == [0, 0, 1]
    got = reports(host, 4, 20)
    assert [r.report_seq for r in got] == list(range(len(got)))
    # After the sweep: the identical command is a lost ACTIVE_DONE's resend.
    await host.send(4, cmd)
    again = await host.wait_for(is_done(4, 20), timeout_s=scaled(10), count=2)
    assert again[1].message == first_done.message
    assert len(reports(host, 4, 20)) == len(got)
    # Any other command starts a new sweep.
    done = await sweep(host, 4, m.SetActive(round=20, polls=2, first=1, last=5, give_up=0))
    assert done.polls_sent == 8


async def test_set_passive_aborts_at_once_and_names_rounds(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    sim, host = rig
    await host.send(5, m.SetPassive(0))  # idle: already passive
    await host.send(5, m.SetActive(round=30, polls=200, first=1, last=5, give_up=0))
    await host.wait_for(lambda h: isinstance(h.message, m.RssiReport) and h.src == 5, timeout_s=scaled(5))
    await host.send(5, m.SetPassive(31))  # not the round running
    await host.send(5, m.SetPassive(30))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 5, timeout_s=scaled(5), count=4)
    statuses = [a.status for a in acks(host, m.AmType.SET_PASSIVE, 5)]
    assert statuses == [0, 3, 0]
    count = len(reports(host, 5, 30))
    await host.quiet(2.0 / SCALE * 10)  # 2 s of simulated time: 20 more polls had it gone on
    assert len(reports(host, 5, 30)) == count
    assert not [h for h in host.of(m.ActiveDone, 5)]
    assert sim.counters()["sweeps_aborted"] == 1


async def test_give_up_skips_a_dead_peer(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    sim, host = rig
    sim.network.kill(4)
    done = await sweep(host, 2, m.SetActive(round=40, polls=10, first=1, last=5, give_up=3))
    assert done.polls_sent == 3 * 10 + 3
    assert 4 not in {e.peer for r in reports(host, 2, 40) for e in r.exchanges}
    done = await sweep(host, 2, m.SetActive(round=41, polls=10, first=1, last=5, give_up=0))
    assert done.polls_sent == 4 * 10


async def test_ids_without_a_sensor_cost_polls_but_never_reply(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    _, host = rig
    done = await sweep(host, 3, m.SetActive(round=50, polls=3, first=1, last=8, give_up=0))
    assert done.polls_sent == 7 * 3
    assert {e.peer for r in reports(host, 3, 50) for e in r.exchanges} <= {1, 2, 4, 5}


async def test_a_repeated_frame_is_acked_again_but_not_acted_on(
    rig: tuple[EmbeddedSimulator, SimHost],
) -> None:
    sim, host = rig
    pkt = m.to_packet(m.SetPassive(0), dest=3, src=0)
    frame = frames.HostFrame(seq=0x77, packet=pkt)
    assert await host.send_frame(frame) == 1
    assert await host.send_frame(frame) == 1  # ACKed again
    # The same bytes under another seq are a new frame.
    assert await host.send_frame(frames.HostFrame(seq=0x78, packet=pkt)) == 1
    await host.wait_for(lambda h: isinstance(h.message, m.Ack) and h.src == 3, timeout_s=scaled(5), count=2)
    await host.quiet(0.2)
    assert len(acks(host, m.AmType.SET_PASSIVE, 3)) == 2
    assert sim.counters()["repeats"] == 1


async def test_frames_of_another_group_and_bad_crcs(rig: tuple[EmbeddedSimulator, SimHost]) -> None:
    sim, host = rig
    foreign = m.to_packet(m.SetPassive(0), dest=BCAST, src=0, group=0x99)
    assert await host.send_frame(frames.HostFrame(seq=1, packet=foreign)) == 1
    wire = bytearray(
        frames.encode_frame(frames.HostFrame(seq=2, packet=m.to_packet(m.SetPassive(0), dest=2, src=0)))
    )
    wire[-2] ^= 0xFF
    host.write_raw(bytes(wire))
    host.write_raw(b"\x01\x02garbage\x7e\x7e")
    await host.send(2, m.SetPassive(0))
    await host.wait_for(lambda h: isinstance(h.message, m.Ack), timeout_s=scaled(5))
    await host.quiet(0.2)
    assert [h.src for h in host.of(m.Ack)] == [2]
    counters = sim.counters()
    assert counters["foreign_group"] == 1
    assert counters["bad_frames"] >= 1


async def test_the_serial_line_and_the_radio_take_their_time() -> None:
    from snapd.sim.timing import airtime_s, serial_time_s

    assert serial_time_s(576, 57600) == pytest.approx(0.1)
    # CC1000: 19.2 kbit/s of data; 28 preamble + 2 sync + 7 header + payload + 2 CRC bytes.
    assert airtime_s(4) == pytest.approx((28 + 2 + 7 + 4 + 2) * 8 / 19200)


async def test_tcp_like_ser2net() -> None:
    import asyncio

    from snapd.sim import serve_tcp

    tcp = await serve_tcp("paper-exp1", "127.0.0.1", 0, seed=1, time_scale=SCALE)
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", tcp.port)
        pkt = m.to_packet(m.Discover(nonce=5, backoff_ms=100), dest=BCAST, src=0)
        writer.write(frames.encode_frame(frames.HostFrame(seq=9, packet=pkt)))
        await writer.drain()
        decoder = frames.FrameDecoder()
        got: list[frames.Frame] = []
        async with asyncio.timeout(scaled(5)):
            while sum(isinstance(f, frames.MoteFrame) for f in got) < 5:
                got += decoder.feed(await reader.read(4096))
        assert got[0] == frames.AckFrame(seq=9)
        # A second client is refused while the first is connected.
        r2, w2 = await asyncio.open_connection("127.0.0.1", tcp.port)
        async with asyncio.timeout(scaled(5)):
            assert await r2.read(100) == b""
        w2.close()
        writer.close()
        await writer.wait_closed()
    finally:
        await tcp.close()
