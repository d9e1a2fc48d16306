"""A seeded random mix of commands, reports, line noise and pulled cables: the link's invariants hold."""

from __future__ import annotations

import random

import pytest

from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.link import LinkDown, LinkState, SerialLink
from tests.fakes.harness import FakeOpener, wait_until
from tests.fakes.transport import WireProfile


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize(
    "profile", [WireProfile(), WireProfile("bytewise", byte_at_a_time=True)], ids=lambda p: p.name
)
async def test_random_traffic_and_unplugs(seed: int, profile: WireProfile) -> None:
    rng = random.Random(seed)
    opener = FakeOpener(profile=profile)
    link = SerialLink(opener, ack_timeout_s=2.0, reconnect_min_s=0.001, reconnect_max_s=0.005, rng=rng)
    delivered: list[int] = []

    def on_packet(packet: frames.AmPacket) -> None:
        message = m.from_packet(packet)
        assert isinstance(message, m.ActiveDone)
        delivered.append(message.round)

    link.subscribe(on_packet)
    await link.start()
    await link.wait_up(5)
    sent_ok: list[int] = []
    must_arrive: list[int] = []  # reports followed by a completed round trip on the same port
    in_flight: list[int] = []
    emitted: list[int] = []
    unplugs = 0
    try:
        for step in range(300):
            port = opener.current
            roll = rng.random()
            if roll < 0.4:
                emitted.append(step)
                in_flight.append(step)
                port.relay.emit(2, m.ActiveDone(step, 0, 0, 0))
            elif roll < 0.75:
                try:
                    await link.send(m.to_packet(m.SetPassive(step), dest=9, src=0))
                except LinkDown:
                    continue
                sent_ok.append(step)
                must_arrive += in_flight  # FIFO: the ACK came after them
                in_flight = []
            elif roll < 0.85:
                # Line noise, then a sync: whatever partial frame the noise began ends there.
                port.conn.to_host(rng.randbytes(rng.randrange(1, 50)) + b"\x7e")
            elif roll < 0.95:
                good = bytearray(
                    frames.encode_frame(
                        frames.MoteFrame(m.to_packet(m.ActiveDone(0, 0, 0, 0), dest=0, src=2))
                    )
                )
                good[5] ^= 0x40
                port.conn.to_host(bytes(good))
            else:
                unplugs += 1
                in_flight = []  # still queued before the failure, but the test owes nothing here
                (port.conn.unplug if rng.random() < 0.5 else port.conn.hang_up)()
                downs = unplugs
                await wait_until(lambda: link.counters()["link_downs"] == downs)  # noqa: B023 - awaited here
                await wait_until(lambda: link.state is LinkState.UP)
        acted = [
            msg.round for port in opener.ports for _, msg in port.relay.acted if isinstance(msg, m.SetPassive)
        ]
        assert acted == sent_ok  # every acknowledged command acted on exactly once, in order
        assert delivered == sorted(set(delivered))  # nothing twice, nothing reordered
        assert set(delivered) <= set(emitted)
        assert set(must_arrive) <= set(delivered)
        counts = link.counters()
        assert counts["link_downs"] == counts["reconnects"] == unplugs
        assert counts["acks"] == len(sent_ok)
        assert counts["callback_errors"] == 0  # the noise never passed for a frame
        assert counts["bad_crc"] > 0
    finally:
        await link.stop()
