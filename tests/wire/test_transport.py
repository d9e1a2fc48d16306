"""Serial URLs, and open_serial over a real pty and a real TCP socket on 127.0.0.1."""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import Iterator
from pathlib import Path

import pytest

from snapd.errors import ConfigError
from snapd.wire.transport import (
    Connection,
    PortBusy,
    PortUnavailable,
    SerialUrl,
    open_serial,
    parse_serial_url,
)
from tests.timeouts import scaled


@pytest.mark.parametrize(
    ("url", "port", "baud"),
    [
        ("/dev/ttyUSB0", "/dev/ttyUSB0", 57600),
        ("socket://127.0.0.1:2001", "socket://127.0.0.1:2001", 57600),
        ("socket://relay.lan:7000", "socket://relay.lan:7000", 57600),
        ("serial@/dev/ttyUSB1:115200", "/dev/ttyUSB1", 115200),
        ("serial@/dev/ttyUSB1:mica2", "/dev/ttyUSB1", 57600),
        ("serial@/dev/ttyUSB1:micaz", "/dev/ttyUSB1", 57600),
        ("serial@/dev/ttyUSB1:iris", "/dev/ttyUSB1", 57600),
        ("serial@/dev/ttyUSB1:TelosB", "/dev/ttyUSB1", 115200),
        ("serial@/dev/serial/by-id/usb-FTDI:0:telosb", "/dev/serial/by-id/usb-FTDI:0", 115200),
    ],
)
def test_urls_parse(url: str, port: str, baud: int) -> None:
    assert parse_serial_url(url) == SerialUrl(url=url, port=port, baudrate=baud)


def test_tinyos_network_and_serialforwarder_sources_parse() -> None:
    # network@ is raw TCP (what socket:// is); sf@ is a SerialForwarder: packets, no frames.
    assert parse_serial_url("network@127.0.0.1:10002") == SerialUrl(
        url="network@127.0.0.1:10002", port="socket://127.0.0.1:10002", baudrate=57600
    )
    assert parse_serial_url("sf@localhost:9002") == SerialUrl(
        url="sf@localhost:9002", port="sf@localhost:9002", baudrate=57600, framing="sf"
    )
    assert parse_serial_url("sf@[::1]:9002").framing == "sf"


def test_default_baud_applies_only_where_none_is_named() -> None:
    assert parse_serial_url("/dev/ttyS0", baudrate=9600).baudrate == 9600
    assert parse_serial_url("serial@/dev/ttyS0:telosb", baudrate=9600).baudrate == 115200


@pytest.mark.parametrize(
    ("url", "problem"),
    [
        ("", "empty"),
        ("sim://paper-exp1", "resolve them to a device first"),
        ("socket://nohost", "socket://HOST:PORT"),
        ("socket://host:99999", "1..65535"),
        ("socket://:80", "socket://HOST:PORT"),
        ("serial@/dev/ttyUSB0", "serial@PORT:BAUD"),
        ("serial@/dev/ttyUSB0:mica3", "unknown platform 'mica3' (known: iris, mica2, micaz, telosb"),
        ("serial@/dev/ttyUSB0:0", "not positive"),
        ("rfc2217://host:1", "unknown scheme 'rfc2217'"),
        # TinyOS packet sources that are not well formed are refused, not opened as file paths
        # (and retried for ever).
        ("network@127.0.0.1", "expected network@HOST:PORT"),
        ("network@127.0.0.1:0", "1..65535"),
        ("sf@localhost", "expected sf@HOST:PORT"),
        ("sf@:9002", "expected sf@HOST:PORT"),
        ("tossim-serial@localhost:9002", "unknown TinyOS packet source 'tossim-serial@'"),
        ("ttyUSB0", "not a device path (no /)"),
        ("localhost:9002", "not a device path (no /)"),
    ],
)
def test_bad_urls_are_config_errors_naming_the_url(url: str, problem: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_serial_url(url)
    assert f"serial URL {url!r}" in str(info.value)
    assert problem in str(info.value)


@pytest.fixture
def pty_pair() -> Iterator[tuple[int, str]]:
    master, slave = os.openpty()
    tty.setraw(slave)
    name = os.ttyname(slave)
    yield master, name
    os.close(slave)
    with contextlib.suppress(OSError):
        os.close(master)


async def test_pty_round_trip(pty_pair: tuple[int, str]) -> None:
    master, name = pty_pair
    conn = await open_serial(f"serial@{name}:mica2")
    try:
        os.write(master, b"\x7e\x43\x11\x8f\x5a\x7e")
        assert await conn.read() == b"\x7e\x43\x11\x8f\x5a\x7e"
        await conn.write(b"\x7e\x7d\x5e\x7e")
        await asyncio.sleep(0)
        got = b""
        async with asyncio.timeout(scaled(5)):
            while len(got) < 4:
                await asyncio.sleep(0.005)
                with contextlib.suppress(BlockingIOError):
                    got += os.read(master, 100)
        assert got == b"\x7e\x7d\x5e\x7e"
    finally:
        await conn.close()
        await conn.close()  # idempotent


async def test_second_open_of_a_port_is_refused_naming_it(pty_pair: tuple[int, str], tmp_path: Path) -> None:
    _, name = pty_pair
    conn = await open_serial(name)
    try:
        with pytest.raises(PortBusy, match=f"serial port {name} is in use"):
            await open_serial(name)
        link = tmp_path / "ttyRELAY"
        link.symlink_to(name)
        with pytest.raises(PortBusy):
            await open_serial(str(link))  # the same device under another name
    finally:
        await conn.close()
    again = await open_serial(name)  # released on close
    await again.close()


async def test_missing_device_is_unavailable_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / "ttyNOPE"
    with pytest.raises(PortUnavailable, match=f"cannot open serial port {missing}"):
        await open_serial(str(missing))


async def test_sim_urls_are_refused() -> None:
    with pytest.raises(ConfigError, match="sim://"):
        await open_serial("sim://paper-exp1")


async def test_closing_the_master_is_a_read_error(pty_pair: tuple[int, str]) -> None:
    master, name = pty_pair
    conn = await open_serial(name)
    try:
        os.close(master)
        with pytest.raises(OSError, match=name):
            await conn.read()
    finally:
        await conn.close()


async def test_socket_url_round_trip_and_end_of_stream() -> None:
    received: asyncio.Queue[bytes] = asyncio.Queue()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        # Speak only after the client did: opening a socket:// port discards what already arrived.
        received.put_nowait(await reader.readexactly(3))
        writer.write(b"\x7e\x43\x11\x8f\x5a\x7e")
        await writer.drain()
        writer.close()
        await writer.wait_closed()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    try:
        conn = await open_serial(f"socket://127.0.0.1:{port}")
        try:
            await conn.write(b"abc")
            assert await asyncio.wait_for(received.get(), scaled(5)) == b"abc"
            got = b""
            async with asyncio.timeout(scaled(5)):
                while len(got) < 6:
                    got += await conn.read()
            assert got == b"\x7e\x43\x11\x8f\x5a\x7e"
            async with asyncio.timeout(scaled(5)):
                with pytest.raises(OSError, match="socket disconnected"):
                    await _read_to_the_end(conn)
        finally:
            await conn.close()
    finally:
        server.close()
        await server.wait_closed()


async def test_socket_refused_is_unavailable() -> None:
    server = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    server.close()
    await server.wait_closed()
    with pytest.raises(PortUnavailable, match=f"socket://127.0.0.1:{port}"):
        await open_serial(f"socket://127.0.0.1:{port}")


async def _read_to_the_end(conn: Connection) -> None:
    while await conn.read():
        pass


async def test_a_cancelled_open_releases_the_port(pty_pair: tuple[int, str]) -> None:
    _, name = pty_pair
    opening = asyncio.create_task(open_serial(name))
    await asyncio.sleep(0)  # the open is under way in its thread
    opening.cancel()
    with pytest.raises(asyncio.CancelledError):
        await opening
    # The thread finishes the open after the cancel; the port must be closed again, not leaked.
    async with asyncio.timeout(scaled(5)):
        while True:
            try:
                conn = await open_serial(name)
            except PortBusy:
                await asyncio.sleep(0.01)
                continue
            break
    await conn.close()
