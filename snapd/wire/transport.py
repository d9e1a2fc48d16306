"""Serial URLs -> an open byte stream, through pyserial-asyncio (or asyncio's TCP) behind one opener.

Everything above this module sees only ``Connection`` (read, write, close), so the backend can be
swapped (pyserial-asyncio has had no release since 2021) and tests can plug in fakes.

Accepted addresses (docs/protocol.md, "Where the relay is"): a device path (``/dev/ttyUSB0``);
``socket://HOST:PORT`` (serial over TCP, as ser2net serves it); the TinyOS MOTECOM forms
``serial@PORT:BAUD`` and ``serial@PORT:PLATFORM``, ``network@HOST:PORT`` (raw TCP, the same as
``socket://``) and ``sf@HOST:PORT`` (a TinyOS 2.x SerialForwarder: packets, not frames, see
``snapd.wire.sf``). ``sim://`` URLs are resolved by the daemon through ``snapd.sim`` into a
device path before they get here. Anything else is a ConfigError naming the address, never a
port retried for ever.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Literal, Protocol

import serial
import serial_asyncio

from snapd.errors import ConfigError, SnapdError
from snapd.wire import sf

DEFAULT_BAUD = 57600
PLATFORM_BAUD: dict[str, int] = {"mica2": 57600, "micaz": 57600, "iris": 57600, "telosb": 115200}
"""Baud rates of the TinyOS platforms' serial ports, as MOTECOM's ``serial@PORT:PLATFORM`` names them."""

_READ_CHUNK = 4096


class TransportError(SnapdError):
    """The serial port could not be opened or used."""


class PortBusy(TransportError):
    """Another process (another snapd, say) holds the port open exclusively."""

    def __init__(self, port: str) -> None:
        super().__init__(
            f"serial port {port} is in use: another program (another snapd?) holds it open exclusively"
        )
        self.port = port


class PortUnavailable(TransportError):
    """The port does not exist or cannot be opened."""

    def __init__(self, port: str, problem: str) -> None:
        super().__init__(f"cannot open serial port {port}: {problem}")
        self.port = port
        self.problem = problem


@dataclass(frozen=True, slots=True)
class SerialUrl:
    """A parsed serial URL: what to open and at which speed."""

    url: str
    port: str
    """A device path, ``socket://HOST:PORT``, or ``sf@HOST:PORT``."""
    baudrate: int
    framing: Literal["hdlc", "sf"] = "hdlc"
    """hdlc: TinyOS serial frames with ACKs (``frames``); sf: SerialForwarder packets (``sf``)."""


def _bad_url(url: str, problem: str) -> ConfigError:
    return ConfigError(f"serial URL {url!r}: {problem}")


FORMS = (
    "a device path (/dev/ttyUSB0), socket://HOST:PORT, serial@PORT:BAUD, network@HOST:PORT or sf@HOST:PORT"
)


def _host_port(url: str, rest: str, form: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    host = host.removeprefix("[").removesuffix("]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise _bad_url(url, f"expected {form} with a port in 1..65535")
    return host, int(port)


def split_host_port(url: str) -> tuple[str, int]:
    """The host and port of ``socket://``, ``network@`` or ``sf@`` (parsed already)."""
    for prefix in ("socket://", "network@", "sf@"):
        if url.startswith(prefix):
            return _host_port(url, url[len(prefix) :], f"{prefix}HOST:PORT")
    raise _bad_url(url, "not a TCP address")


def _parse_motecom(url: str, rest: str) -> tuple[str, int]:
    port, sep, speed = rest.rpartition(":")
    if not sep or not port or not speed:
        raise _bad_url(url, "expected serial@PORT:BAUD or serial@PORT:PLATFORM")
    if speed.isdigit():
        baud = int(speed)
        if baud <= 0:
            raise _bad_url(url, f"baud rate {speed} is not positive")
        return port, baud
    platform = speed.lower()
    if platform not in PLATFORM_BAUD:
        known = ", ".join(sorted(PLATFORM_BAUD))
        raise _bad_url(url, f"unknown platform {speed!r} (known: {known}; or give a baud rate)")
    return port, PLATFORM_BAUD[platform]


def parse_serial_url(url: str, *, baudrate: int = DEFAULT_BAUD) -> SerialUrl:
    """Parse a serial URL; ``baudrate`` applies to forms that do not name one.

    Raises ConfigError naming the URL and what is wrong with it.
    """
    text = url.strip()
    if not text:
        raise _bad_url(url, "empty")
    scheme, sep, rest = text.partition("://")
    if sep:
        if scheme == "socket":
            _host_port(url, rest, "socket://HOST:PORT")
            return SerialUrl(url=url, port=text, baudrate=baudrate)
        if scheme == "sim":
            raise _bad_url(url, "sim:// URLs are served by the simulator; resolve them to a device first")
        raise _bad_url(url, f"unknown scheme {scheme!r}: use {FORMS}")
    source, at, rest = text.partition("@")
    if at and "/" not in source:
        # A TinyOS packet source (MOTECOM): serial@, network@ or sf@.
        if source == "serial":
            port, baud = _parse_motecom(url, rest)
            return SerialUrl(url=url, port=port, baudrate=baud)
        if source == "network":
            _host_port(url, rest, "network@HOST:PORT")
            return SerialUrl(url=url, port=f"socket://{rest}", baudrate=baudrate)
        if source == "sf":
            _host_port(url, rest, "sf@HOST:PORT")
            return SerialUrl(url=url, port=text, baudrate=baudrate, framing="sf")
        raise _bad_url(url, f"unknown TinyOS packet source {source + '@'!r}: use {FORMS}")
    if "/" not in text:
        raise _bad_url(url, f"not a device path (no /) nor an address: use {FORMS}")
    return SerialUrl(url=url, port=text, baudrate=baudrate)


class Connection(Protocol):
    """An open byte stream to the relay: what the link needs, and all it needs."""

    async def read(self) -> bytes:
        """Some bytes as they arrive; ``b""`` at end of stream; OSError on a read error."""
        ...

    async def write(self, data: bytes) -> None:
        """Queue ``data`` and wait until the transport drained it; OSError on a write error."""
        ...

    async def close(self) -> None:
        """Close the stream; safe to call more than once."""
        ...


Opener = Callable[[], Awaitable[Connection]]


class StreamConnection:
    """A Connection over an asyncio stream pair (what pyserial-asyncio hands out)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, name: str) -> None:
        self._reader = reader
        self._writer = writer
        self.name = name

    async def read(self) -> bytes:
        try:
            return await self._reader.read(_READ_CHUNK)
        except serial.SerialException as err:
            raise OSError(f"{self.name}: {err}") from err

    async def write(self, data: bytes) -> None:
        if self._writer.is_closing():
            raise OSError(f"{self.name}: port closed")
        try:
            self._writer.write(data)
            await self._writer.drain()
        except serial.SerialException as err:
            raise OSError(f"{self.name}: {err}") from err

    async def close(self) -> None:
        if self._writer.is_closing():
            return
        self._writer.close()
        # A port that vanished can fail to close cleanly; it is closed either way.
        with contextlib.suppress(OSError, serial.SerialException):
            await self._writer.wait_closed()


def _open_error(port: str, err: Exception) -> TransportError:
    text = str(err)
    # pyserial's exclusive open is an advisory flock(): it says so in this message (and only here).
    if "exclusively lock" in text:
        return PortBusy(port)
    return PortUnavailable(port, text)


async def open_serial(url: str, *, baudrate: int = DEFAULT_BAUD) -> Connection:
    """Open the port a serial URL names, exclusively (a second opener gets PortBusy).

    The blocking open (a TCP connect for ``socket://`` can take seconds) runs in a thread, so the
    event loop never stalls. Raises ConfigError for a bad URL, PortBusy or PortUnavailable
    (naming the port) otherwise.
    """
    target = parse_serial_url(url, baudrate=baudrate)
    if target.framing == "sf":
        return await open_forwarder(target.port)
    kwargs: dict[str, object] = {"baudrate": target.baudrate}
    if not target.port.startswith("socket://"):
        kwargs["exclusive"] = True
    opening = asyncio.ensure_future(asyncio.to_thread(serial.serial_for_url, target.port, **kwargs))
    try:
        port = await asyncio.shield(opening)
    except asyncio.CancelledError:
        opening.add_done_callback(_close_opened)  # the thread still finishes: release the port
        raise
    except (serial.SerialException, OSError, ValueError) as err:
        raise _open_error(target.port, err) from err
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(loop=loop)
    protocol = asyncio.StreamReaderProtocol(reader, loop=loop)
    transport, _ = await serial_asyncio.connection_for_serial(loop, lambda: protocol, port)
    writer = asyncio.StreamWriter(transport, protocol, reader, loop)
    return StreamConnection(reader, writer, target.port)


CONNECT_TIMEOUT_S = 10.0


async def open_forwarder(address: str, *, timeout_s: float = CONNECT_TIMEOUT_S) -> Connection:
    """Connect to a TinyOS SerialForwarder (``sf@HOST:PORT``) and exchange the version bytes.

    Raises PortUnavailable naming the address when it cannot connect or the peer is not a
    SerialForwarder (the link retries it with backoff, as a port that is not plugged in)."""
    host, port = split_host_port(address)
    try:
        async with asyncio.timeout(timeout_s):
            reader, writer = await asyncio.open_connection(host, port)
    except TimeoutError:
        raise PortUnavailable(address, f"no connection within {timeout_s} s") from None
    except OSError as err:
        raise PortUnavailable(address, err.strerror or str(err)) from None
    try:
        await sf.exchange_versions(reader, writer)
    except OSError as err:
        writer.close()
        raise PortUnavailable(address, str(err)) from None
    return StreamConnection(reader, writer, address)


def _close_opened(opening: asyncio.Future[serial.Serial]) -> None:
    if not opening.cancelled() and opening.exception() is None:
        opening.result().close()
