"""Serial URLs -> an open byte stream, through pyserial-asyncio behind one opener.

Everything above this module sees only ``Connection`` (read, write, close), so the backend can be
swapped (pyserial-asyncio has had no release since 2021) and tests can plug in fakes.

Accepted URLs (README, The serial link): a device path (``/dev/ttyUSB0``); ``socket://HOST:PORT`` (serial
over TCP, as ser2net serves it); the TinyOS MOTECOM forms ``serial@PORT:BAUD`` and
``serial@PORT:PLATFORM``. ``sim://`` URLs are resolved by the daemon through ``snapd.sim`` into a
device path before they get here.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Protocol

import serial
import serial_asyncio

from snapd.errors import ConfigError, SnapdError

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
    """A device path, or ``socket://HOST:PORT``."""
    baudrate: int


def _bad_url(url: str, problem: str) -> ConfigError:
    return ConfigError(f"serial URL {url!r}: {problem}")


def _parse_socket(url: str, rest: str) -> None:
    host, sep, port = rest.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise _bad_url(url, "expected socket://HOST:PORT with a port in 1..65535")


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
            _parse_socket(url, rest)
            return SerialUrl(url=url, port=text, baudrate=baudrate)
        if scheme == "sim":
            raise _bad_url(url, "sim:// URLs are served by the simulator; resolve them to a device first")
        raise _bad_url(url, f"unknown scheme {scheme!r} (use a device path, socket://, or serial@)")
    if text.startswith("serial@"):
        port, baud = _parse_motecom(url, text[len("serial@") :])
        return SerialUrl(url=url, port=port, baudrate=baud)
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


def _close_opened(opening: asyncio.Future[serial.Serial]) -> None:
    if not opening.cancelled() and opening.exception() is None:
        opening.result().close()
