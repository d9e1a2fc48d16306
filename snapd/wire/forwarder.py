"""``snapd run --sf-listen HOST:PORT``: a TinyOS 2.x SerialForwarder beside the daemon.

Every packet the relay sends up reaches every connected SerialForwarder client (TinyOS's own
tools: ``Listen``, ``MsgReader``, ``MoteIF``), and every packet a client writes goes down to the
relay over the daemon's link (acknowledged like the daemon's own commands), so that a TinyOS
user's tools can watch the network while snapd owns the serial port. The protocol is
``snapd.wire.sf``. A client that cannot keep up loses packets (counted), never the daemon's time.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Protocol

from snapd.wire import frames, sf
from snapd.wire.link import LinkError

log = logging.getLogger(__name__)

QUEUE_PACKETS = 1000
"""Packets kept for a client that reads slowly; past that its packets are dropped."""


class PacketLink(Protocol):
    """What the forwarder needs of the link: packets up, and a way to send one down."""

    def subscribe(self, callback: Callable[[frames.AmPacket], None]) -> Callable[[], None]: ...

    async def send(self, packet: frames.AmPacket) -> None: ...


class _Client:
    def __init__(self, peer: str, writer: asyncio.StreamWriter) -> None:
        self.peer = peer
        self.writer = writer
        self.queue: asyncio.Queue[bytes] = asyncio.Queue(QUEUE_PACKETS)


class SerialForwarder:
    """The server; ``start()`` binds it, ``stop()`` closes it and every client."""

    def __init__(self, link: PacketLink, host: str, port: int, *, mtu: int = frames.DEFAULT_MTU) -> None:
        self.link = link
        self.host = host
        self.port = port
        self.mtu = mtu
        self.bound: tuple[str, int] | None = None
        self._server: asyncio.Server | None = None
        self._clients: set[_Client] = set()
        self._tasks: set[asyncio.Task[None]] = set()
        self._unsubscribe: Callable[[], None] | None = None
        self._counts = dict.fromkeys(
            (
                "clients_accepted",
                "handshake_failures",
                "packets_to_clients",
                "packets_dropped",
                "packets_from_clients",
                "bad_packets_from_clients",
                "send_failures",
            ),
            0,
        )

    @property
    def clients(self) -> int:
        return len(self._clients)

    def counters(self) -> dict[str, int]:
        return dict(self._counts)

    async def start(self) -> None:
        """Listen; OSError (the address is taken, say) is the caller's to report."""
        self._server = await asyncio.start_server(self._serve, self.host, self.port, reuse_address=True)
        sock = self._server.sockets[0].getsockname()
        self.bound = (str(sock[0]), int(sock[1]))
        self._unsubscribe = self.link.subscribe(self._on_packet)
        log.info("SerialForwarder on %s:%d (sf@%s:%d)", *self.bound, *self.bound)

    async def stop(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None
        if self._server is not None:
            self._server.close()
            self._server = None
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError):
                await task

    def _on_packet(self, packet: frames.AmPacket) -> None:
        if not self._clients:
            return
        data = sf.encode_packet(packet)
        for client in self._clients:
            try:
                client.queue.put_nowait(data)
                self._counts["packets_to_clients"] += 1
            except asyncio.QueueFull:
                self._counts["packets_dropped"] += 1

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        peername = writer.get_extra_info("peername")
        peer = f"{peername[0]}:{peername[1]}" if peername else "a client"
        try:
            try:
                await sf.exchange_versions(reader, writer)
            except (sf.HandshakeError, OSError) as err:
                self._counts["handshake_failures"] += 1
                log.warning("SerialForwarder client %s: %s", peer, err)
                return
            client = _Client(peer, writer)
            self._counts["clients_accepted"] += 1
            self._clients.add(client)
            log.info("SerialForwarder client %s connected", peer)
            sender = asyncio.create_task(self._send_to(client), name=f"sf to {peer}")
            try:
                await self._read_from(client, reader)
            finally:
                self._clients.discard(client)
                sender.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await sender
                log.info("SerialForwarder client %s left", peer)
        finally:
            self._tasks.discard(task)
            writer.close()
            with contextlib.suppress(OSError):
                await writer.wait_closed()

    async def _send_to(self, client: _Client) -> None:
        with contextlib.suppress(OSError):
            while True:
                data = await client.queue.get()
                client.writer.write(data)
                await client.writer.drain()

    async def _read_from(self, client: _Client, reader: asyncio.StreamReader) -> None:
        while True:
            try:
                size = (await reader.readexactly(1))[0]
                body = await reader.readexactly(size)
            except (asyncio.IncompleteReadError, OSError):
                return
            try:
                packet = sf.parse_packet(body, self.mtu)
            except frames.FrameError as err:
                self._counts["bad_packets_from_clients"] += 1
                log.debug("SerialForwarder client %s: packet dropped: %s", client.peer, err)
                continue
            self._counts["packets_from_clients"] += 1
            try:
                await self.link.send(packet)
            except LinkError as err:
                self._counts["send_failures"] += 1
                log.debug("SerialForwarder client %s: packet not delivered: %s", client.peer, err)
