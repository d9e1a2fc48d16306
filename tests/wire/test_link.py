"""SerialLink over fake ports: stop-and-wait, resends, repeats, subscribers, supervision, counters."""

from __future__ import annotations

import asyncio
import itertools
import logging
import random

import pytest

from snapd.logs import TRACE
from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.link import LinkDown, LinkEvent, LinkState, NotAcknowledged, SerialLink, backoff_delays
from snapd.wire.transport import PortUnavailable
from tests.fakes.harness import FakeOpener, wait_until
from tests.fakes.transport import MATRIX, WireProfile


def _packet(i: int, dest: int = 2) -> frames.AmPacket:
    return m.to_packet(m.SetPassive(i), dest=dest, src=frames.SNAP_ADDRESS)


async def _started(opener: FakeOpener, **kwargs: object) -> SerialLink:
    """A started link; its ACK timeout is generous unless a test asks for resends (loaded machine)."""
    kwargs.setdefault("ack_timeout_s", 2.0)
    link = SerialLink(opener, **kwargs)  # type: ignore[arg-type]
    await link.start()
    await link.wait_up(5)
    return link


@pytest.mark.parametrize("profile", MATRIX, ids=lambda p: p.name)
async def test_every_send_is_acted_on_exactly_once(profile: WireProfile) -> None:
    opener = FakeOpener(profile=profile)
    # Short ACK timeouts only where frames get lost: elsewhere a resend would be load, not loss.
    ack_timeout_s = 0.03 if profile.loss else 2.0
    link = await _started(opener, ack_timeout_s=ack_timeout_s, max_retries=10, rng=random.Random(1))
    try:
        for i in range(1, 31):
            await link.send(_packet(i))
        relay = opener.current.relay
        assert [msg for _, msg in relay.acted] == [m.SetPassive(i) for i in range(1, 31)]
        counts = link.counters()
        assert counts["acks"] == 30
        if profile.loss:
            assert counts["retries"] > 0
        else:
            assert counts["retries"] == 0
            assert relay.repeats == 0
    finally:
        await link.stop()


@pytest.mark.parametrize("profile", MATRIX, ids=lambda p: p.name)
async def test_mote_packets_reach_subscribers_in_order(profile: WireProfile) -> None:
    opener = FakeOpener(profile=profile)
    link = await _started(opener, ack_timeout_s=0.05 if profile.loss else 2.0, max_retries=10)
    got: list[frames.AmPacket] = []
    link.subscribe(got.append)
    try:
        relay = opener.current.relay
        sent = [m.ActiveDone(r, 1, 1, 1) for r in range(1, 41)]
        for msg in sent:
            relay.emit(3, msg)
        await link.send(_packet(1))  # a round trip: everything emitted before has been read
        decoded = [msg for msg in map(m.from_packet, got) if isinstance(msg, m.ActiveDone)]
        if profile.loss:
            assert 0 < len(decoded) < len(sent)
            it = iter(sent)
            assert all(msg in it for msg in decoded)  # an ordered subsequence: nothing reordered
        else:
            assert decoded == sent
    finally:
        await link.stop()


async def test_first_seq_is_random_per_open_and_then_increments() -> None:
    opener = FakeOpener()
    link = await _started(opener, rng=random.Random(42))
    try:
        for i in range(3):
            await link.send(_packet(i))
        expected = random.Random(42)
        first = expected.randrange(256)
        seqs = [frames.FrameDecoder().feed(w)[0] for w in opener.current.conn.written]
        assert [f.seq for f in seqs if isinstance(f, frames.HostFrame)] == [
            first,
            (first + 1) % 256,
            (first + 2) % 256,
        ]
        opener.current.conn.unplug()
        await wait_until(lambda: len(opener.ports) == 2 and link.state is LinkState.UP)
        await link.send(_packet(9))
        again = frames.FrameDecoder().feed(opener.current.conn.written[0])[0]
        assert isinstance(again, frames.HostFrame)
        assert again.seq == expected.randrange(256)
    finally:
        await link.stop()


async def test_lost_ack_means_resend_and_the_relay_sees_a_repeat() -> None:
    opener = FakeOpener()
    link = await _started(opener, ack_timeout_s=0.05, max_retries=5)
    try:
        opener.current.relay.drop_serial_acks = 2
        await link.send(_packet(5))
        relay = opener.current.relay
        # Two resends at least (a loaded machine may add one); every one a repeat, acted on once.
        assert relay.repeats == link.counters()["retries"] >= 2
        assert relay.acted == [(2, m.SetPassive(5))]
        assert len(set(opener.current.conn.written)) == 1  # resent unchanged
    finally:
        await link.stop()


async def test_no_ack_at_all_is_not_acknowledged_after_the_retry_limit() -> None:
    opener = FakeOpener()
    link = await _started(opener, ack_timeout_s=0.01, max_retries=2)
    try:
        opener.current.relay.drop_serial_acks = 100
        with pytest.raises(NotAcknowledged, match="did not acknowledge seq"):
            await link.send(_packet(5))
        assert len(opener.current.conn.written) == 3
        counts = link.counters()
        assert (counts["retries"], counts["send_failures"]) == (2, 1)
        assert link.state is LinkState.UP  # a silent relay is not a broken port
    finally:
        await link.stop()


async def test_a_late_ack_completes_the_send_and_its_twin_is_stale() -> None:
    written: list[bytes] = []

    class LateAcker:
        def __init__(self) -> None:
            self.inbox: asyncio.Queue[bytes] = asyncio.Queue()

        async def read(self) -> bytes:
            return await self.inbox.get()

        async def write(self, data: bytes) -> None:
            written.append(data)
            frame = frames.FrameDecoder().feed(data)[0]
            assert isinstance(frame, frames.HostFrame)
            ack = frames.encode_frame(frames.AckFrame(frame.seq))
            # The first write's ACK is late: it arrives only after the resend, followed by the
            # resend's own ACK, which then finds no send waiting.
            if len(written) == 2:
                self.inbox.put_nowait(ack)
                self.inbox.put_nowait(ack)

        async def close(self) -> None:
            pass

    async def open_late() -> LateAcker:
        return LateAcker()

    link = SerialLink(open_late, ack_timeout_s=0.2, max_retries=3)
    await link.start()
    await link.wait_up(5)
    try:
        await link.send(_packet(1))
        assert len(written) >= 2
        # One ACK completes the send; the ACK of every other write finds nothing waiting.
        await wait_until(lambda: link.counters()["stale_acks"] == len(written) - 1)
        assert link.counters()["acks"] == 1
    finally:
        await link.stop()


async def test_one_frame_outstanding_at_a_time() -> None:
    opener = FakeOpener(profile=WireProfile("delayed", delay_s=0.002))
    link = await _started(opener)
    try:
        await asyncio.gather(*(link.send(_packet(i)) for i in range(10)))
        relay = opener.current.relay
        # Every write was a new frame following the previous one's ACK: no resends, no overlap.
        assert relay.host_frames == 10
        assert sorted(msg.round for _, msg in relay.acted if isinstance(msg, m.SetPassive)) == list(range(10))
        assert link.counters()["retries"] == 0
    finally:
        await link.stop()


async def test_send_while_down_fails_at_once() -> None:
    link = SerialLink(FakeOpener())
    with pytest.raises(LinkDown, match="link is down"):
        await link.send(_packet(1))


async def test_oversized_packet_is_refused_naming_the_mtu() -> None:
    link = await _started(FakeOpener())
    try:
        with pytest.raises(Exception, match="exceeds the MTU of 28"):
            await link.send(frames.AmPacket(2, 0, 0x22, 0x60, bytes(29)))
    finally:
        await link.stop()


@pytest.mark.parametrize("how", ["unplug", "hang_up", "write_error"])
async def test_a_pulled_cable_fails_the_pending_send_and_the_link_comes_back(how: str) -> None:
    opener = FakeOpener()
    events: list[LinkEvent] = []
    link = SerialLink(opener, ack_timeout_s=5, reconnect_min_s=0.01, reconnect_max_s=0.02)
    link.on_state(events.append)
    await link.start()
    await link.wait_up(5)
    try:
        port = opener.current
        port.relay.drop_serial_acks = 1
        if how == "write_error":
            await port.conn.close()
            with pytest.raises(LinkDown, match="write failed"):
                await link.send(_packet(1))
        else:
            pending = asyncio.create_task(link.send(_packet(1)))
            await wait_until(lambda: port.relay.host_frames == 1)
            getattr(port.conn, how)()
            with pytest.raises(LinkDown, match="link went down"):
                await pending
        await wait_until(lambda: len(opener.ports) == 2 and link.state is LinkState.UP)
        await link.send(_packet(2))
        assert opener.current.relay.acted == [(2, m.SetPassive(2))]
        assert [e.state for e in events] == [LinkState.UP, LinkState.DOWN, LinkState.UP]
        reason = {"unplug": "read error", "hang_up": "end of stream", "write_error": "write error"}[how]
        assert reason in events[1].reason
        counts = link.counters()
        assert (counts["reconnects"], counts["link_downs"]) == (1, 1)
    finally:
        await link.stop()


async def test_open_failures_are_survived_whatever_they_raise(caplog: pytest.LogCaptureFixture) -> None:
    opener = FakeOpener(
        failures=[PortUnavailable("/dev/x", "gone"), RuntimeError("backend bug"), OSError("EIO")]
    )
    link = SerialLink(opener, reconnect_min_s=0.001, reconnect_max_s=0.004)
    with caplog.at_level(logging.WARNING, logger="snapd.wire.link"):
        await link.start()
        await link.wait_up(5)
    try:
        assert link.counters()["open_failures"] == 3
        assert "cannot open (cannot open serial port /dev/x: gone)" in caplog.text
        await link.send(_packet(1))
    finally:
        await link.stop()


def test_backoff_doubles_and_is_capped() -> None:
    assert list(itertools.islice(backoff_delays(0.1, 1.0), 6)) == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]


async def test_a_failing_subscriber_is_counted_and_others_still_get_packets() -> None:
    opener = FakeOpener()
    link = await _started(opener)
    got: list[frames.AmPacket] = []

    def broken(packet: frames.AmPacket) -> None:
        raise RuntimeError("subscriber bug")

    link.subscribe(broken)
    unsubscribe = link.subscribe(got.append)
    try:
        opener.current.relay.emit(2, m.ActiveDone(1, 2, 3, 4))
        await link.send(_packet(1, dest=9))
        assert len(got) == 1
        assert link.counters()["callback_errors"] == 1
        unsubscribe()
        opener.current.relay.emit(2, m.ActiveDone(1, 2, 3, 4))
        await link.send(_packet(2, dest=9))
        assert len(got) == 1
    finally:
        await link.stop()


async def test_garbage_and_bad_frames_are_counted_by_reason() -> None:
    opener = FakeOpener()
    link = await _started(opener)
    try:
        conn = opener.current.conn
        good = frames.encode_frame(frames.MoteFrame(frames.AmPacket(0, 2, 0x22, 0x68, bytes(8))))
        bad_crc = good[:-2] + bytes([good[-2] ^ 1]) + good[-1:]
        conn.to_host(b"noise" + bad_crc + b"\x7e\x01\x7e" + bytes([0x7E, 0x99, 0, 0, 0, 0x7E]))
        await link.send(_packet(1, dest=9))
        counts = link.counters()
        assert counts["bad_crc"] == 2  # the corrupted frame; the protocol 0x99 frame fails its CRC too
        assert counts["too_short"] == 1
        assert counts["resyncs"] == 1
        assert counts["frames_in"] == 1  # the ACK
    finally:
        await link.stop()


async def test_stop_fails_a_pending_send_and_ends_the_supervisor() -> None:
    opener = FakeOpener()
    link = await _started(opener, ack_timeout_s=5)
    opener.current.relay.drop_serial_acks = 1
    pending = asyncio.create_task(link.send(_packet(1)))
    await wait_until(lambda: opener.current.relay.host_frames == 1)
    await link.stop()
    with pytest.raises(LinkDown):
        await pending
    assert link.state is LinkState.DOWN
    assert opener.current.conn.closed


async def test_trace_level_logs_raw_bytes(caplog: pytest.LogCaptureFixture) -> None:
    opener = FakeOpener()
    with caplog.at_level(TRACE, logger="snapd.wire.link"):
        link = await _started(opener, rng=random.Random(0))
        try:
            await link.send(_packet(1))
        finally:
            await link.stop()
    assert logging.getLevelName(TRACE) == "TRACE"
    assert "tx 7e 44" in caplog.text
    assert "rx 7e 43" in caplog.text


async def test_running_tracks_the_supervisor_not_the_cable() -> None:
    opener = FakeOpener()
    link = SerialLink(opener, reconnect_min_s=0.01)
    assert not link.running
    await link.start()
    await link.wait_up(5)
    assert link.running
    opener.failures = [OSError("unplugged")] * 3
    opener.current.conn.unplug()
    await wait_until(lambda: link.counters()["open_failures"] >= 1)
    assert link.running  # down and reconnecting is not dead
    await link.wait_up(5)
    await link.stop()
    assert not link.running


async def test_a_bug_in_the_supervisor_costs_one_connection_not_the_link(
    caplog: pytest.LogCaptureFixture,
) -> None:
    class FailsOnce(random.Random):
        calls = 0

        def randrange(self, *args: object, **kwargs: object) -> int:
            self.calls += 1
            if self.calls == 1:
                raise RuntimeError("injected bug")
            return 17

    opener = FakeOpener()
    link = SerialLink(opener, reconnect_min_s=0.001, rng=FailsOnce())
    with caplog.at_level(logging.ERROR, logger="snapd.wire.link"):
        await link.start()
        await link.wait_up(5)
    try:
        assert link.counters()["supervisor_errors"] == 1
        assert "supervisor error; reconnecting" in caplog.text
        assert len(opener.ports) == 2
        assert opener.ports[0].conn.closed
        await link.send(_packet(1))
    finally:
        await link.stop()


async def test_a_write_that_never_completes_takes_the_link_down() -> None:
    class Wedged:
        def __init__(self) -> None:
            self.inbox: asyncio.Queue[bytes] = asyncio.Queue()
            self.closed = False

        async def read(self) -> bytes:
            return await self.inbox.get()

        async def write(self, data: bytes) -> None:
            await asyncio.Event().wait()  # a port that never drains

        async def close(self) -> None:
            self.closed = True
            self.inbox.put_nowait(b"")

    ports: list[Wedged] = []

    async def open_wedged() -> Wedged:
        ports.append(Wedged())
        return ports[-1]

    link = SerialLink(open_wedged, write_timeout_s=0.05, reconnect_min_s=0.01)
    await link.start()
    await link.wait_up(5)
    try:
        with pytest.raises(LinkDown, match=r"write did not complete in 0\.05 s"):
            await link.send(_packet(1))
        await wait_until(lambda: len(ports) == 2 and link.state is LinkState.UP)
        assert ports[0].closed
    finally:
        await link.stop()


@pytest.mark.parametrize(
    "kwargs",
    [
        {"ack_timeout_s": 0},
        {"write_timeout_s": -1},
        {"max_retries": -1},
        {"reconnect_min_s": 2, "reconnect_max_s": 1},
    ],
)
def test_nonsense_settings_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match="need"):
        SerialLink(FakeOpener(), **kwargs)  # type: ignore[arg-type]


async def test_a_failing_tap_is_counted_and_costs_nothing() -> None:
    def full_disk(direction: str, data: bytes) -> None:
        raise OSError("No space left on device")

    opener = FakeOpener()
    link = SerialLink(opener, tap=full_disk)
    await link.start()
    await link.wait_up(5)
    try:
        await link.send(_packet(1, dest=9))
        counts = link.counters()
        assert counts["tap_errors"] == 2  # the write and the ACK read
        assert (counts["acks"], counts["link_downs"]) == (1, 0)
    finally:
        await link.stop()


async def test_a_cancelled_send_leaves_the_link_ready_for_the_next() -> None:
    opener = FakeOpener()
    link = await _started(opener, ack_timeout_s=5)
    try:
        relay = opener.current.relay
        relay.drop_serial_acks = 1
        pending = asyncio.create_task(link.send(_packet(1, dest=9)))
        await wait_until(lambda: relay.host_frames == 1)
        pending.cancel()
        with pytest.raises(asyncio.CancelledError):
            await pending
        await link.send(_packet(2, dest=9))  # the lock and the ACK waiter were released
        assert [msg for _, msg in relay.acted] == [m.SetPassive(1), m.SetPassive(2)]
        assert link.counters()["acks"] == 1
    finally:
        await link.stop()


async def test_open_failures_are_logged_with_their_reason_at_a_bounded_rate(
    caplog: pytest.LogCaptureFixture,
) -> None:
    # `snapd run --serial /dev/ttyNOPE` logged one warning and then nothing. Now: the first
    # failure at once, then at most one line a minute (the link's clock, 5 s per attempt here),
    # and one line when the port opens; link.reason says why meanwhile.
    opener = FakeOpener()
    opener.failures = [OSError("[Errno 2] No such file or directory: '/dev/ttyNOPE'")] * 100
    now = [0.0]

    def clock() -> float:
        now[0] += 5.0
        return now[0]

    link = SerialLink(opener, reconnect_min_s=0.001, reconnect_max_s=0.001, clock=clock)
    with caplog.at_level(logging.INFO, logger="snapd.wire.link"):
        await link.start()
        assert link.reason is not None
        assert "No such file or directory" in link.reason
        await link.wait_up(30)
        assert link.reason is None  # up
        await link.stop()
    lines = [r.getMessage() for r in caplog.records if r.name == "snapd.wire.link"]
    failing = [line for line in lines if "cannot open" in line]
    # 100 failures over 500 s of the clock: the first, then one each 60 s (8 more), never more.
    assert len(failing) == 9, failing
    assert all("No such file or directory" in line for line in failing)
    assert "still cannot open after 13 attempts in 60 s" in failing[1]
    assert [line for line in lines if "opened after" in line] == [
        "serial link: opened after 100 failed attempts in 500 s"
    ]
    assert link.reason == "stopped"
