"""tinyos3's own SerialForwarder client (``MoteIF`` over ``SFSource``), made to run on Python 3.

tinyos3 2.1.2.3 is the TinyOS 2.x Python SDK with its imports renamed; its SerialForwarder
path still has Python 2 code in it. Each workaround below is in the test, never in snapd:

- ``MoteIF`` imports the package as ``tinyos``: that name is pointed at tinyos3.
- ``MoteIF()`` forks a watcher process (``utils.Watcher``) to catch Ctrl-C: a stand-in that
  does nothing replaces it (a forked pytest would run the rest of the suite twice).
- ``SocketIO.read`` and ``SFProtocol`` mix ``str`` and ``bytes`` (``""`` + recv, ``chr(len)``,
  ``partner[0] != "U"``); ``SerialPacket.offset_data`` divides with ``/`` (a float offset).
- ``MoteIF.sendMsg`` builds its packet in a ``str``; the bytes version below does the same steps.
- ``ThreadTaskRunner.start`` calls the deprecated ``Thread.setDaemon`` (a warning, an error here).

What remains is tinyos3's: the SerialForwarder handshake and packet framing
(``SFProtocol``), the reader thread (``PacketSource``), the packet parsing and dispatch by AM
type (``MoteIF.dispatchPacket``, ``SerialPacket``, ``Message``).
"""

from __future__ import annotations

import importlib
import sys
import threading
import types
from collections.abc import Callable
from typing import Any

import tinyos3

# MoteIF's absolute imports name the package "tinyos".
sys.modules.setdefault("tinyos", tinyos3)


class _NoWatcher:
    @classmethod
    def getInstance(cls) -> _NoWatcher:  # tinyos3 calls it by this name
        return cls()


_watcher = types.ModuleType("tinyos.utils.Watcher")
_watcher.Watcher = _NoWatcher  # type: ignore[attr-defined]
sys.modules["tinyos.utils.Watcher"] = _watcher

SFProtocol: Any = importlib.import_module("tinyos.packet.SFProtocol")
SocketIO: Any = importlib.import_module("tinyos.packet.SocketIO")
ThreadTask: Any = importlib.import_module("tinyos.packet.ThreadTask")
SerialPacketModule: Any = importlib.import_module("tinyos.message.SerialPacket")
MessageModule: Any = importlib.import_module("tinyos.message.Message")
MoteIFModule: Any = importlib.import_module("tinyos.message.MoteIF")
PacketSource: Any = importlib.import_module("tinyos.packet.PacketSource")

Message = MessageModule.Message


def _read(self: Any, count: int) -> bytes:
    data = b""
    while count - len(data) > 0:
        if self.isDone():
            raise SocketIO.IODone()
        try:
            chunk = self.socket.recv(count - len(data))
        except TimeoutError:
            continue
        if not chunk:  # the forwarder closed the connection
            raise SocketIO.IODone()
        data += chunk
    return data


def _open(self: Any) -> None:
    self.outs.write((SFProtocol.VERSION + SFProtocol.SUBVERSION).encode())
    partner = self.ins.read(2)
    if partner[:1] != SFProtocol.VERSION.encode():
        raise SFProtocol.SFProtocolException("protocol version error")
    self.platform = SFProtocol.PLATFORM_UNKNOWN


def _write_packet(self: Any, packet: bytes) -> None:
    if len(packet) > 255:
        raise SFProtocol.SFProtocolException("packet too long")
    self.outs.write(bytes((len(packet),)) + packet)


def _start(self: Any, task: Any) -> None:
    threading.Thread(None, task, daemon=True).start()


def _offset_data(self: Any, index1: int) -> int:
    if index1 < 0:
        raise IndexError
    return (56 + index1 * 8) // 8


SocketIO.SocketIO.read = _read
SFProtocol.SFProtocol.open = _open
SFProtocol.SFProtocol.writePacket = _write_packet
ThreadTask.ThreadTaskRunner.start = _start
SerialPacketModule.SerialPacket.offset_data = _offset_data


def send_msg(source: Any, dest: int, am_type: int, group: int, payload: bytes) -> None:
    """``MoteIF.sendMsg``'s steps with bytes: the serial header by ``SerialPacket``, then the
    dispatch byte, header and payload written to the source."""
    header = SerialPacketModule.SerialPacket(bytes(7))
    header.set_header_dest(dest)
    header.set_header_group(group)
    header.set_header_type(am_type)
    header.set_header_length(len(payload))
    source.writePacket(bytes((0,)) + header.dataGet()[:7] + payload)


def message_class(am_type: int) -> type:
    """A tinyos3 Message class for one AM type (what mig would generate, without accessors)."""

    class _Msg(Message):  # type: ignore[misc, valid-type]
        @classmethod
        def get_amType(cls) -> int:  # tinyos3 calls it by this name
            return am_type

    return _Msg


class Collector:
    """A MoteIF listener that keeps what it receives: (AM type, source address, payload)."""

    def __init__(self) -> None:
        self.received: list[tuple[int, int, bytes]] = []
        self.lock = threading.Lock()
        self.changed = threading.Condition(self.lock)

    def receive(self, source: Any, msg: Any) -> None:
        with self.changed:
            self.received.append((msg.get_amType(), msg.getAddr(), bytes(msg.dataGet())))
            self.changed.notify_all()

    def wait_for(self, check: Callable[[list[tuple[int, int, bytes]]], bool], timeout_s: float) -> bool:
        with self.changed:
            return self.changed.wait_for(lambda: check(self.received), timeout_s)


def mote_if() -> Any:
    return MoteIFModule.MoteIF()


def finish_all() -> None:
    PacketSource.finishAll()
