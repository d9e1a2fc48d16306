"""RelayClient over a fake relay: the commands of a round, waiters, subscriptions, drops."""

from __future__ import annotations

import asyncio
import logging
import random
from collections.abc import AsyncIterator
from dataclasses import dataclass

import pytest

from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.link import LinkDown, LinkEvent, LinkState, SerialLink
from snapd.wire.relay import AnswerTimeout, RelayClient
from tests.fakes.harness import FakeOpener, wait_until
from tests.fakes.relay import FakeRelay
from tests.fakes.transport import MATRIX, WireProfile
from tests.timeouts import scaled

OK = m.AckStatus.OK


@dataclass
class Setup:
    opener: FakeOpener
    link: SerialLink
    client: RelayClient

    @property
    def relay(self) -> FakeRelay:
        return self.opener.current.relay


@pytest.fixture
async def setup() -> AsyncIterator[Setup]:
    opener = FakeOpener(node_ids=(1, 2, 3))
    # Generous timeouts, so that a loaded machine never turns an answer into a timeout; the tests
    # of timeouts pass short ones explicitly.
    link = SerialLink(opener, ack_timeout_s=2.0, rng=random.Random(5))
    client = RelayClient(
        link, answer_timeout_s=2.0, broadcast_window_s=0.05, passive_on_up=False, rng=random.Random(6)
    )
    await client.start()
    await link.start()
    await link.wait_up(5)
    yield Setup(opener, link, client)
    await client.stop()
    await link.stop()
    assert client.pending_waiters == 0


async def test_discover_collects_announces_by_src_without_duplicates(setup: Setup) -> None:
    setup.relay.duplicate_answers = True
    seen: list[tuple[int, m.Message]] = []
    setup.client.subscribe(lambda src, msg: seen.append((src, msg)))
    found = await setup.client.discover(window_s=0.05, backoff_ms=10)
    assert list(found) == [1, 2, 3]
    assert found[1].is_relay
    assert not found[2].is_relay
    assert {a.nonce for a in found.values()} == {random.Random(6).randrange(1 << 16)}
    assert len(seen) == 6  # subscribers see every ANNOUNCE, duplicates too
    assert setup.relay.acted == [(frames.BROADCAST, m.Discover(found[1].nonce, 10))]


async def test_configure_broadcast_and_per_node(setup: Setup) -> None:
    config = m.Configure(tx_power=9, channel=0, poll_interval_ms=100, reply_timeout_ms=50)
    assert await setup.client.configure(config) == {1: OK, 2: OK, 3: OK}
    assert await setup.client.configure(config, dest=2) == {2: OK}
    bad = m.Configure(tx_power=9, channel=5, poll_interval_ms=100, reply_timeout_ms=50)
    assert await setup.client.configure(bad, dest=3) == {3: m.AckStatus.BAD_ARGUMENTS}


async def test_set_active_returns_the_status_and_the_sweep_reaches_subscribers(setup: Setup) -> None:
    reports: list[m.RssiReport] = []
    done: list[m.ActiveDone] = []

    def on_message(src: int, msg: m.Message) -> None:
        assert src == 2
        if isinstance(msg, m.RssiReport):
            reports.append(msg)
        elif isinstance(msg, m.ActiveDone):
            done.append(msg)

    setup.client.subscribe(on_message)
    status = await setup.client.set_active(2, m.SetActive(round=7, polls=4, first=1, last=3, give_up=0))
    assert status is OK
    await wait_until(lambda: len(done) == 1)
    exchanges = [e for r in reports for e in r.exchanges]
    assert sorted((e.peer, e.seq) for e in exchanges) == [(p, s) for p in (1, 3) for s in range(4)]
    assert [r.report_seq for r in reports] == [0, 1, 2]
    assert done == [m.ActiveDone(7, 8, 8, 3)]
    bad = await setup.client.set_active(2, m.SetActive(round=8, polls=0, first=1, last=3, give_up=0))
    assert bad is m.AckStatus.BAD_ARGUMENTS


async def test_set_active_with_a_lost_ack_is_confirmed_by_its_first_report(setup: Setup) -> None:
    setup.relay.drop_answer = lambda src, msg: isinstance(msg, m.Ack)
    status = await setup.client.set_active(3, m.SetActive(round=9, polls=1, first=1, last=3, give_up=0))
    assert status is OK


async def test_an_answer_overtaking_the_serial_ack_is_not_missed(setup: Setup) -> None:
    setup.relay.answer_before_ack = True
    assert await setup.client.set_passive(0, dest=1) == {1: OK}
    assert await setup.client.set_active(1, m.SetActive(3, 1, 1, 3, 0)) is OK


async def test_silent_node_times_out_and_leaves_no_waiter(setup: Setup) -> None:
    setup.relay.nodes[3].silent = True
    with pytest.raises(AnswerTimeout, match=r"no answer to SET_ACTIVE from node 3 within 0\.05 s"):
        await setup.client.set_active(3, m.SetActive(1, 1, 1, 3, 0), timeout_s=0.05)
    assert setup.client.pending_waiters == 0
    with pytest.raises(AnswerTimeout, match="SET_PASSIVE from node 3"):
        await setup.client.set_passive(1, dest=3, timeout_s=0.05)
    assert setup.client.pending_waiters == 0
    assert setup.client.counters()["answer_timeouts"] == 2
    assert await setup.client.set_passive(0) == {1: OK, 2: OK}


async def test_a_cancelled_request_leaves_no_waiter(setup: Setup) -> None:
    setup.relay.nodes[2].silent = True
    task = asyncio.create_task(setup.client.set_active(2, m.SetActive(1, 1, 1, 3, 0), timeout_s=10))
    await wait_until(lambda: setup.client.pending_waiters == 1 and bool(setup.relay.acted))
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert setup.client.pending_waiters == 0


async def test_link_down_while_awaiting_answers_fails_at_once_and_leaves_no_waiter(setup: Setup) -> None:
    setup.relay.nodes[2].silent = True
    task = asyncio.create_task(setup.client.set_passive(4, dest=2, timeout_s=30))
    broadcast = asyncio.create_task(setup.client.discover(window_s=30))
    await wait_until(lambda: setup.client.pending_waiters == 2 and len(setup.relay.acted) == 2)
    setup.opener.current.conn.unplug()
    with pytest.raises(LinkDown, match="link went down while waiting for answers"):
        await task
    with pytest.raises(LinkDown, match="read error"):
        await broadcast
    assert setup.client.pending_waiters == 0


async def test_a_send_that_fails_leaves_no_waiter(setup: Setup) -> None:
    setup.relay.drop_serial_acks = 1
    task = asyncio.create_task(setup.client.set_passive(0, dest=1))
    await wait_until(lambda: setup.relay.host_frames == 1)
    setup.opener.current.conn.unplug()
    with pytest.raises(LinkDown):
        await task
    assert setup.client.pending_waiters == 0


async def test_drops_are_counted_and_bad_payloads_named(
    setup: Setup, caplog: pytest.LogCaptureFixture
) -> None:
    got: list[m.Message] = []
    setup.client.subscribe(lambda src, msg: got.append(msg))
    conn = setup.opener.current.conn

    def mote(group: int, am_type: int, payload: bytes) -> None:
        packet = frames.AmPacket(frames.SNAP_ADDRESS, 2, group, am_type, payload)
        conn.to_host(frames.encode_frame(frames.MoteFrame(packet)))

    with caplog.at_level(logging.WARNING, logger="snapd.wire.relay"):
        mote(0x23, m.AmType.ACTIVE_DONE, bytes(8))  # another network's frame
        mote(0x22, 0x42, b"\x01")  # an AM type this protocol does not know
        mote(0x22, m.AmType.ACTIVE_DONE, bytes(3))  # too short
        mote(0x22, m.AmType.ACK, bytes([0x63, 0, 1, 9]))  # unknown status
        mote(0x22, m.AmType.ACTIVE_DONE, bytes(8))
        await setup.client.set_passive(0, dest=1)
    counts = setup.client.counters()
    assert (counts["foreign_group"], counts["unknown_am_type"], counts["bad_payload"]) == (1, 1, 2)
    assert "ACTIVE_DONE: payload of 3 bytes, expected 8" in caplog.text
    assert "ACK: unknown status 9" in caplog.text
    assert got == [m.ActiveDone(0, 0, 0, 0)]


async def test_a_failing_subscriber_does_not_stop_the_others(setup: Setup) -> None:
    got: list[int] = []

    def broken(src: int, msg: m.Message) -> None:
        raise RuntimeError("bug")

    setup.client.subscribe(broken)
    unsubscribe = setup.client.subscribe(lambda src, msg: got.append(src))
    await setup.client.discover(window_s=0.02)
    assert got == [1, 2, 3]
    assert setup.client.counters()["subscriber_errors"] == 3
    unsubscribe()
    await setup.client.discover(window_s=0.02)
    assert got == [1, 2, 3]


async def test_collect_ends_early_once_every_expected_node_answered(setup: Setup) -> None:
    def match(src: int, msg: m.Message) -> bool:
        return isinstance(msg, m.Ack)

    answers = await setup.client.collect(
        frames.BROADCAST, m.SetPassive(0), match, window_s=30, expected={1, 2, 3}
    )
    assert sorted(a.src for a in answers) == [1, 2, 3]


async def test_set_passive_0_is_broadcast_on_every_link_up() -> None:
    opener = FakeOpener()
    link = SerialLink(opener, reconnect_min_s=0.01)
    client = RelayClient(link, broadcast_window_s=0.02)
    await client.start()
    await link.start()
    try:
        await wait_until(lambda: bool(opener.ports) and bool(opener.current.relay.acted))
        assert opener.current.relay.acted == [(frames.BROADCAST, m.SetPassive(0))]
        opener.current.conn.unplug()
        await wait_until(lambda: len(opener.ports) == 2 and bool(opener.current.relay.acted))
        assert opener.current.relay.acted == [(frames.BROADCAST, m.SetPassive(0))]
    finally:
        await client.stop()
        await link.stop()


@pytest.mark.parametrize("profile", MATRIX, ids=lambda p: p.name)
async def test_the_round_commands_over_the_fake_port_matrix(profile: WireProfile) -> None:
    opener = FakeOpener(profile=profile, node_ids=(1, 2, 3, 4))
    lossy = profile.loss > 0
    link = SerialLink(opener, ack_timeout_s=0.05 if lossy else 2.0, max_retries=10, rng=random.Random(8))
    client = RelayClient(
        link, answer_timeout_s=0.2 if lossy else 2.0, broadcast_window_s=0.3, passive_on_up=False
    )
    done: list[m.ActiveDone] = []
    client.subscribe(lambda src, msg: done.append(msg) if isinstance(msg, m.ActiveDone) else None)
    await client.start()
    await link.start()
    try:
        await link.wait_up(5)
        found = await client.discover(window_s=0.3)
        config = m.Configure(9, 0, 100, 50)
        acks = await client.configure(config, expected=(1, 2, 3, 4))
        statuses: list[m.AckStatus] = []
        for node in (1, 2, 3, 4):
            try:
                statuses.append(await client.set_active(node, m.SetActive(node, 2, 1, 4, 0)))
            except AnswerTimeout:
                assert profile.loss  # only a lost answer can leave a node silent
        if profile.loss:
            # Frames from the motes are not resent: some answers are lost, none is invented.
            assert set(found) <= {1, 2, 3, 4}
            assert set(acks) <= {1, 2, 3, 4}
            assert all(s is OK for s in statuses)
        else:
            assert list(found) == [1, 2, 3, 4]
            assert acks == dict.fromkeys((1, 2, 3, 4), OK)
            assert statuses == [OK] * 4
            await wait_until(lambda: len(done) == 4)
            assert [d.round for d in done] == [1, 2, 3, 4]
        # Host frames are resent until acknowledged and acted on once each, whatever the wire does.
        relay = opener.current.relay
        assert [type(msg).__name__ for _, msg in relay.acted] == ["Discover", "Configure"] + ["SetActive"] * 4
        assert client.pending_waiters == 0
    finally:
        await client.stop()
        await link.stop()


async def test_collect_expecting_nobody_does_not_wait(setup: Setup) -> None:
    answers = await setup.client.collect(
        frames.BROADCAST, m.SetPassive(0), lambda src, msg: True, window_s=60, expected=()
    )
    assert isinstance(answers, list)
    assert setup.relay.acted == [(frames.BROADCAST, m.SetPassive(0))]


async def test_set_passive_0_goes_out_before_any_command_after_link_up() -> None:
    opener = FakeOpener()
    link = SerialLink(opener, ack_timeout_s=2.0, reconnect_min_s=0.01)
    client = RelayClient(link, broadcast_window_s=0.02)
    await client.start()
    await link.start()  # up now; the SET_PASSIVE(0) task is spawned but has not run yet
    try:
        assert await client.set_active(2, m.SetActive(5, 1, 1, 3, 0)) is OK
        kinds = [type(msg) for _, msg in opener.current.relay.acted]
        # The sweep must not be aborted by a SET_PASSIVE(0) written after it.
        assert kinds == [m.SetPassive, m.SetActive]
    finally:
        await client.stop()
        await link.stop()


async def test_commands_do_not_hang_when_the_link_up_task_is_cancelled() -> None:
    opener = FakeOpener()
    link = SerialLink(opener, ack_timeout_s=2.0)
    client = RelayClient(link, broadcast_window_s=0.02)
    await client.start()
    await link.start()
    await client.stop()  # cancels the SET_PASSIVE(0) task before it ever ran
    try:
        # Not listening any more, so no answer comes; but the command is written, not held back.
        async with asyncio.timeout(scaled(5)):
            with pytest.raises(AnswerTimeout):
                await client.set_passive(0, dest=1, timeout_s=0.05)
        assert opener.current.relay.acted == [(1, m.SetPassive(0))]
    finally:
        await link.stop()


async def test_a_cancel_in_the_same_step_as_the_link_going_down_is_not_swallowed(setup: Setup) -> None:
    # Python 3.11's asyncio.wait_for returns the awaited result when the outer task is cancelled in
    # the very step that result arrives, and the cancel is lost: a daemon's stop then waited for
    # ever on its discovery task. The waits use asyncio.timeout, which keeps the cancel.
    setup.relay.nodes[2].silent = True
    task = asyncio.create_task(setup.client.set_passive(4, dest=2, timeout_s=30))
    await wait_until(lambda: setup.client.pending_waiters == 1 and bool(setup.relay.acted))
    setup.client._on_link(LinkEvent(LinkState.DOWN, "unplugged"))  # the waiter's end ...
    task.cancel()  # ... and the cancel, in one step of the loop
    with pytest.raises(asyncio.CancelledError):
        await task
    assert setup.client.pending_waiters == 0
