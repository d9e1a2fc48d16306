"""The round engine over the real link and relay client, against a fake relay behind a real pty."""

from __future__ import annotations

import asyncio
import contextlib
import random
from collections import Counter
from collections.abc import AsyncIterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

from snapd.domain import RoundProgress, RoundState, Sample
from snapd.rounds.engine import (
    Phase,
    Rotation,
    RotationSettings,
    RoundPlan,
    sweep_deadline_s,
    unwrap_seq,
    wire_round_id,
)
from snapd.wire import messages as m
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.pty import PtyRelay
from tests.fakes.rotation import fast_rotation

FAST = fast_rotation(max_retries=2)


class Observer:
    """A RoundObserver that keeps everything it is given."""

    def __init__(self) -> None:
        self.samples_seen: list[Sample] = []
        self.progress_seen: list[tuple[Phase, RoundProgress]] = []

    async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
        self.samples_seen.extend(samples)

    def progress(self, number: int, phase: Phase, progress: RoundProgress) -> None:
        self.progress_seen.append((phase, progress))


@dataclass
class Rig:
    pty: PtyRelay
    link: SerialLink
    relay: RelayClient
    rotation: Rotation


async def _rig(pty: PtyRelay, settings: RotationSettings = FAST) -> AsyncIterator[Rig]:
    link = SerialLink(
        str(pty.path), ack_timeout_s=0.1, max_retries=2, reconnect_min_s=0.05, rng=random.Random(1)
    )
    relay = RelayClient(
        link, answer_timeout_s=0.2, broadcast_window_s=0.1, passive_on_up=True, rng=random.Random(2)
    )
    await link.start()
    await relay.start()
    try:
        await link.wait_up(5.0)
        yield Rig(pty, link, relay, Rotation(relay, link, settings, clock=lambda: 1000.0))
    finally:
        await relay.stop()
        await link.stop()


@contextlib.asynccontextmanager
async def plugged(tmp_path: Path) -> AsyncIterator[PtyRelay]:
    """A fake relay (sensors 1-4) behind a real pty, reached through a symlink."""
    pty = PtyRelay(tmp_path / "relay", node_ids=(1, 2, 3, 4))
    pty.plug()
    try:
        yield pty
    finally:
        pty.unplug()


@pytest.fixture
async def rig(tmp_path: Path) -> AsyncIterator[Rig]:
    async with plugged(tmp_path) as pty:
        async for r in _rig(pty):
            yield r


def test_wire_round_ids_wrap_and_skip_zero() -> None:
    assert [wire_round_id(n) for n in (1, 2, 65535, 65536, 65537, 131070, 131071)] == [
        1,
        2,
        65535,
        1,
        2,
        65535,
        1,
    ]
    with pytest.raises(ValueError, match="start at 1"):
        wire_round_id(0)


def test_report_seq_unwraps_across_256() -> None:
    assert unwrap_seq(-1, 0) == 0
    assert unwrap_seq(254, 1) == 257
    assert unwrap_seq(257, 255) == 255  # a late report from before the wrap
    assert unwrap_seq(10, 13) == 13


def test_sweep_deadline_follows_the_arguments() -> None:
    s = RotationSettings(poll_interval_ms=100, reply_timeout_ms=150, done_margin_s=2.0)
    # 4 peers x 20 polls x max(0.1, 0.15) s + 2 s
    assert sweep_deadline_s(20, 4, s) == pytest.approx(4 * 20 * 0.15 + 2.0)


async def test_a_round_measures_every_directed_link_once(rig: Rig) -> None:
    obs = Observer()
    outcome = await rig.rotation.run_round(7, RoundPlan(polls=5, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE, outcome.detail
    pairs = {(s.tx, s.rx) for s in obs.samples_seen}
    assert pairs == {(a, b) for a in range(1, 5) for b in range(1, 5) if a != b}
    assert len(obs.samples_seen) == 4 * 3 * 5 * 2  # actives x peers x polls x both directions
    assert {s.round for s in obs.samples_seen} == {7}
    assert outcome.progress.samples == len(obs.samples_seen)
    assert outcome.progress.nodes_done == outcome.progress.nodes_total == 4
    assert outcome.progress.reports_lost == 0
    phases = [p for p, _ in obs.progress_seen]
    assert phases[0] is Phase.DISCOVERING
    assert phases[-1] is Phase.ENDED
    assert Phase.ROTATING in phases
    # SET_PASSIVE(0) on open, then the rotation in id order, each SET_ACTIVE sent once
    actives = [(dest, msg) for dest, msg in rig.pty.relay.acted if isinstance(msg, m.SetActive)]
    assert [dest for dest, _ in actives] == [1, 2, 3, 4]
    assert {msg.round for _, msg in actives} == {7}
    assert rig.relay.pending_waiters == 0


async def test_a_duplicated_report_is_counted_once(rig: Rig) -> None:
    rig.pty.relay.duplicate_answers = True
    obs = Observer()
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=4, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE
    # every directed link is measured in two sweeps (each end active once), 4 polls each
    per_link = Counter((s.tx, s.rx) for s in obs.samples_seen)
    assert set(per_link.values()) == {2 * 4}
    assert len(per_link) == 4 * 3
    assert rig.rotation.counters["duplicate_exchanges"] > 0
    assert outcome.progress.reports_lost == 0


async def test_lost_reports_are_counted_from_gaps_and_active_done(rig: Rig) -> None:
    lost: list[tuple[int, int]] = []

    def drop(src: int, message: m.Message) -> bool:
        if isinstance(message, m.RssiReport) and message.report_seq == 1:
            lost.append((src, message.report_seq))
            return True
        return False

    rig.pty.relay.drop_answer = drop
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=3, give_up=0), Observer())
    assert outcome.state is RoundState.COMPLETE
    assert outcome.progress.reports_lost == len(lost) == 4


async def test_a_silent_sensor_fails_alone_and_the_round_goes_on(rig: Rig) -> None:
    rig.pty.relay.nodes[3].silent = True
    obs = Observer()
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), obs)
    # sensor 3 never answered discovery, so the round has three sensors
    assert outcome.state is RoundState.COMPLETE
    assert outcome.progress.nodes_total == 3
    assert 3 not in {s.tx for s in obs.samples_seen}


async def test_a_sensor_that_stops_answering_is_noted_failed(rig: Rig) -> None:
    await rig.rotation.discover()
    rig.pty.relay.nodes[2].silent = True  # known from discovery, then dead
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer())
    assert outcome.state is RoundState.COMPLETE
    assert outcome.progress.failed_nodes == (2,)
    sent = [d for d, msg in rig.pty.relay.acted if isinstance(msg, m.SetActive) and d == 2]
    assert len(sent) == 1 + FAST.max_retries
    assert rig.rotation.counters["node_failures"] == 1


async def test_fewer_than_three_answering_sensors_fail_the_round(rig: Rig) -> None:
    await rig.rotation.discover()
    for node in (2, 3):
        rig.pty.relay.nodes[node].silent = True
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer())
    assert outcome.state is RoundState.FAILED
    assert outcome.reason == "too_few_sensors"
    assert "2 of 4" in (outcome.detail or "")


async def test_a_sensor_of_another_protocol_version_is_listed_and_left_out(rig: Rig) -> None:
    original = rig.pty.relay._answer

    def answer(node: object, message: m.Message) -> None:
        if isinstance(message, m.Discover) and getattr(node, "node_id", 0) == 4:
            # version 2 without its home channel byte is no version snapd speaks
            rig.pty.relay._reply(4, m.Announce(message.nonce, 2, m.RssiKind.DBM, 3000, 15, 0))
            return
        original(node, message)  # type: ignore[arg-type]

    rig.pty.relay._answer = answer  # type: ignore[method-assign]
    obs = Observer()
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE
    assert 4 in rig.rotation.nodes
    assert not rig.rotation.nodes[4].eligible
    assert {d for d, msg in rig.pty.relay.acted if isinstance(msg, m.SetActive)} == {1, 2, 3}


async def test_stop_mid_round_sends_set_passive(rig: Rig) -> None:
    class Stopper(Observer):
        async def samples(self, number: int, active: int, samples: Sequence[Sample]) -> None:
            await super().samples(number, active, samples)
            rig.rotation.request_stop()

    outcome = await rig.rotation.run_round(3, RoundPlan(polls=2, give_up=0), Stopper())
    assert outcome.state is RoundState.STOPPED
    assert outcome.progress.nodes_done == 0
    last = rig.pty.relay.acted[-1]
    assert last == (0xFFFF, m.SetPassive(wire_round_id(3)))


async def test_busy_sensor_gets_set_passive_then_set_active_again(rig: Rig) -> None:
    busy_once = {1}
    original = rig.pty.relay._set_active

    def set_active(node: object, cmd: m.SetActive) -> None:
        src = getattr(node, "node_id", 0)
        if src in busy_once:
            busy_once.discard(src)
            rig.pty.relay._reply(src, m.Ack(m.AmType.SET_ACTIVE, cmd.round, m.AckStatus.BUSY))
            return
        original(node, cmd)  # type: ignore[arg-type]

    rig.pty.relay._set_active = set_active  # type: ignore[method-assign]
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer())
    assert outcome.state is RoundState.COMPLETE
    to_one = [msg for d, msg in rig.pty.relay.acted if d == 1]
    kinds = [type(msg).__name__ for msg in to_one]
    assert kinds == ["SetActive", "SetPassive", "SetActive"]
    assert to_one[1] == m.SetPassive(0)
    assert rig.rotation.counters["busy_answers"] == 1


async def test_a_lost_active_done_is_recovered_by_the_identical_resend(rig: Rig) -> None:
    dropped: list[int] = []

    def drop(src: int, message: m.Message) -> bool:
        if isinstance(message, m.ActiveDone) and src == 2 and not dropped:
            dropped.append(src)
            return True
        return False

    rig.pty.relay.drop_answer = drop
    obs = Observer()
    outcome = await rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), obs)
    assert outcome.state is RoundState.COMPLETE
    assert outcome.progress.failed_nodes == ()
    to_two = [msg for d, msg in rig.pty.relay.acted if d == 2 and isinstance(msg, m.SetActive)]
    assert len(to_two) == 2
    assert to_two[0] == to_two[1]
    assert len(obs.samples_seen) == 4 * 3 * 2 * 2


async def test_link_lost_for_good_fails_the_round(tmp_path: Path) -> None:
    async with plugged(tmp_path) as pty:
        async for rig in _rig(pty):
            await rig.rotation.discover()
            pty.unplug()  # and never plugged back
            outcome = await asyncio.wait_for(
                rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer()), 10.0
            )
            assert outcome.state is RoundState.FAILED
            assert outcome.reason == "link_lost"


async def test_a_relay_that_stops_acknowledging_fails_the_round(rig: Rig) -> None:
    await rig.rotation.discover()
    rig.pty.relay.drop_serial_acks = 1 << 30  # the port stays open, but no frame is acknowledged again
    outcome = await asyncio.wait_for(
        rig.rotation.run_round(1, RoundPlan(polls=2, give_up=0), Observer()), 10.0
    )
    assert outcome.state is RoundState.FAILED
    assert outcome.reason == "link_lost"
    assert "acknowledg" in (outcome.detail or "")
    assert rig.relay.pending_waiters == 0
