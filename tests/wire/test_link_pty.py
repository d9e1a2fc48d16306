"""SerialLink and RelayClient over a real pty behind a udev-style symlink, including the unplug."""

from __future__ import annotations

import asyncio
import os
import random
import termios
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from snapd.errors import ConfigError
from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.link import LinkEvent, LinkState, SerialLink
from snapd.wire.relay import RelayClient
from snapd.wire.transport import PortBusy, PortUnavailable
from tests.fakes.harness import wait_until
from tests.fakes.pty import PtyRelay
from tests.timeouts import scaled


@pytest.fixture
async def pty_relay(tmp_path: Path) -> AsyncIterator[PtyRelay]:
    relay = PtyRelay(tmp_path / "serial" / "by-id-relay", node_ids=(1, 2, 3, 4))
    relay.path.parent.mkdir()
    relay.plug()
    yield relay
    relay.unplug()


async def test_a_round_over_the_pty(pty_relay: PtyRelay) -> None:
    link = SerialLink(f"serial@{pty_relay.path}:mica2", ack_timeout_s=2, rng=random.Random(3))
    client = RelayClient(link, broadcast_window_s=0.3, passive_on_up=False, rng=random.Random(4))
    reports: list[m.RssiReport] = []
    client.subscribe(lambda src, msg: reports.append(msg) if isinstance(msg, m.RssiReport) else None)
    await client.start()
    await link.start()
    try:
        await link.wait_up(5)
        found = await client.discover(window_s=0.3)
        assert list(found) == [1, 2, 3, 4]
        config = m.Configure(tx_power=5, channel=0, poll_interval_ms=100, reply_timeout_ms=50)
        assert await client.configure(config, window_s=5, expected=(1, 2, 3, 4)) == dict.fromkeys(
            (1, 2, 3, 4), m.AckStatus.OK
        )
        assert await client.set_active(4, m.SetActive(1, 10, 1, 4, 0), timeout_s=5) is m.AckStatus.OK
        await wait_until(lambda: sum(len(r.exchanges) for r in reports) == 30)
        assert link.counters()["bad_crc"] == 0
        assert pty_relay.relay.repeats == 0
    finally:
        await client.stop()
        await link.stop()


async def test_unplug_mid_traffic_then_a_new_pty_behind_the_same_path(pty_relay: PtyRelay) -> None:
    link = SerialLink(str(pty_relay.path), ack_timeout_s=2, reconnect_min_s=0.01, reconnect_max_s=0.05)
    events: list[LinkEvent] = []
    link.on_state(events.append)
    got: list[int] = []

    def on_packet(packet: frames.AmPacket) -> None:
        message = m.from_packet(packet)
        if isinstance(message, m.ActiveDone):
            got.append(message.round)

    link.subscribe(on_packet)
    await link.start()
    try:
        await link.wait_up(5)
        for r in range(1, 51):
            pty_relay.relay.emit(2, m.ActiveDone(r, 0, 0, 0))
        await wait_until(lambda: len(got) == 50)
        # Mid-traffic: more frames on their way, a command in flight, then the cable goes.
        for r in range(51, 61):
            pty_relay.relay.emit(2, m.ActiveDone(r, 0, 0, 0))
        pending = asyncio.create_task(link.send(m.to_packet(m.SetPassive(0), dest=9, src=0)))
        await asyncio.sleep(0)
        pty_relay.unplug()
        await wait_until(lambda: link.state is LinkState.DOWN)
        await asyncio.gather(pending, return_exceptions=True)
        before = list(got)
        pty_relay.plug()
        await wait_until(lambda: link.state is LinkState.UP, timeout_s=scaled(10))
        for r in range(100, 121):
            pty_relay.relay.emit(3, m.ActiveDone(r, 0, 0, 0))
        await link.send(m.to_packet(m.SetPassive(7), dest=9, src=0))
        await wait_until(lambda: got[-1:] == [120])
        # Everything received before the unplug is still there, in order, nothing twice, and
        # everything sent after the new plug arrived.
        assert got[: len(before)] == before
        assert before[:50] == list(range(1, 51))
        assert got == sorted(set(got))
        assert got[len(before) :] == list(range(100, 121))
        assert [e.state for e in events] == [LinkState.UP, LinkState.DOWN, LinkState.UP]
        counts = link.counters()
        assert (counts["reconnects"], counts["link_downs"]) == (1, 1)
    finally:
        await link.stop()


async def test_a_second_link_on_the_same_port_is_refused_at_start_naming_it(pty_relay: PtyRelay) -> None:
    first = SerialLink(str(pty_relay.path))
    await first.start()
    try:
        assert first.state is LinkState.UP
        second = SerialLink(str(pty_relay.path))
        with pytest.raises(PortBusy, match=f"serial port {pty_relay.path} is in use"):
            await second.start()
        assert not second.running
    finally:
        await first.stop()


async def test_a_device_plugged_in_after_start_is_picked_up(tmp_path: Path) -> None:
    pty = PtyRelay(tmp_path / "ttyLATE")
    link = SerialLink(str(pty.path), reconnect_min_s=0.01, reconnect_max_s=0.05)
    await link.start()  # nothing there yet: not an error, the link waits for it
    try:
        assert link.state is LinkState.DOWN
        assert link.counters()["open_failures"] == 1
        pty.plug()
        await link.wait_up(5)
        await link.send(m.to_packet(m.SetPassive(0), dest=2, src=0))
        assert pty.relay.acted == [(2, m.SetPassive(0))]
    finally:
        await link.stop()
        pty.unplug()


async def test_fail_fast_start_names_the_busy_port(pty_relay: PtyRelay) -> None:
    first = SerialLink(str(pty_relay.path))
    await first.start(fail_fast=True)
    try:
        second = SerialLink(str(pty_relay.path))
        with pytest.raises(PortBusy, match=f"serial port {pty_relay.path} is in use"):
            await second.start(fail_fast=True)
        assert second.state is LinkState.DOWN
        await second.stop()
    finally:
        await first.stop()


async def test_fail_fast_start_names_a_missing_device(tmp_path: Path) -> None:
    link = SerialLink(str(tmp_path / "ttyGONE"))
    with pytest.raises(PortUnavailable, match="ttyGONE"):
        await link.start(fail_fast=True)


def test_a_bad_url_is_a_config_error_at_construction() -> None:
    with pytest.raises(ConfigError, match="serial URL 'serial@/dev/ttyUSB0:mica9'"):
        SerialLink("serial@/dev/ttyUSB0:mica9")


async def test_a_plain_device_path_opens_at_the_configured_baud_rate() -> None:
    master, slave = os.openpty()
    link = SerialLink(os.ttyname(slave), baudrate=115200, reconnect_min_s=0.01)
    try:
        await link.start()
        await link.wait_up(5)
        assert termios.tcgetattr(slave)[5] == termios.B115200
    finally:
        await link.stop()
        os.close(master)
        os.close(slave)
