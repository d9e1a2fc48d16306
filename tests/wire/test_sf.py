"""The SerialForwarder protocol: packet framing, the version exchange, and the link over ``sf@``
against a forwarder written here from the protocol's description (two bytes ``U `` each way,
then one length byte and that many bytes per packet)."""

from __future__ import annotations

import asyncio
import contextlib
import re
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from snapd.wire import frames, sf
from snapd.wire.link import LinkState, SerialLink
from snapd.wire.transport import PortUnavailable, open_forwarder
from tests.timeouts import scaled

PACKET = frames.AmPacket(dest=0, src=3, group=0x22, am_type=0x61, payload=b"\xbe\xef\x01\x01\x0b\xb8\x00\x00")
# dispatch 00, dest 0000, src 0003, length 08, group 22, type 61, payload
WIRE = bytes.fromhex("10 00 0000 0003 08 22 61 beef01010bb80000")


def test_a_packet_is_its_length_the_dispatch_byte_and_the_active_message() -> None:
    assert sf.encode_packet(PACKET) == WIRE
    assert sf.parse_packet(WIRE[1:]) == PACKET


def test_the_docs_example_is_this_packet() -> None:
    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    example = re.search(r"```\n(10  00  0000 0003 [0-9a-f ]+)\nlen disp", doc)
    assert example is not None
    assert bytes.fromhex(example.group(1)) == WIRE


def test_the_decoder_reassembles_packets_split_anywhere_and_drops_bad_ones() -> None:
    not_am = bytes((3, 0x01, 0xAA, 0xBB))  # dispatch 0x01: not an active message
    short = bytes((4, 0x00, 0, 0, 0))  # an AM header cut short
    stream = WIRE + not_am + short + WIRE
    for cut in range(len(stream) + 1):
        decoder = sf.PacketDecoder()
        got = decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])
        assert got == [frames.MoteFrame(PACKET), frames.MoteFrame(PACKET)], cut
        assert decoder.stats.dropped == {"unknown_dispatch": 1, "too_short": 1}
        assert decoder.stats.bytes_in == len(stream)
        assert decoder.stats.bytes_dropped == len(not_am) + len(short)


@dataclass
class Forwarder:
    """A SerialForwarder's server side, scripted by the test."""

    host: str = "127.0.0.1"
    port: int = 0
    greeting: bytes = b"U "
    received: list[bytes] = field(default_factory=list)
    clients: asyncio.Queue[asyncio.StreamWriter] = field(default_factory=asyncio.Queue)
    hello: bytes = b""

    async def serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(self.greeting)
        await writer.drain()
        try:
            with contextlib.suppress(asyncio.IncompleteReadError, ConnectionError):
                self.hello = await reader.readexactly(2)
                await self.clients.put(writer)
                while True:
                    size = (await reader.readexactly(1))[0]
                    self.received.append(await reader.readexactly(size))
        finally:
            writer.close()


@contextlib.asynccontextmanager
async def forwarder(greeting: bytes = b"U ") -> AsyncIterator[Forwarder]:
    fake = Forwarder(greeting=greeting)
    server = await asyncio.start_server(fake.serve, "127.0.0.1", 0)
    fake.port = server.sockets[0].getsockname()[1]
    try:
        yield fake
    finally:
        server.close()
        await server.wait_closed()


async def _until(check: object, timeout_s: float = scaled(10.0)) -> None:
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not check():  # type: ignore[operator]
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def test_the_link_speaks_the_serialforwarder_protocol() -> None:
    async with forwarder() as fake:
        link = SerialLink(f"sf@127.0.0.1:{fake.port}", reconnect_min_s=0.05, reconnect_max_s=0.1)
        assert link.framing == "sf"
        got: list[frames.AmPacket] = []
        link.subscribe(got.append)
        await link.start(fail_fast=True)
        try:
            await link.wait_up(10)
            writer = await asyncio.wait_for(fake.clients.get(), scaled(10))
            assert fake.hello == b"U "  # the client's half of the version exchange
            # Up: the forwarder's packets reach subscribers, split however TCP splits them.
            writer.write(WIRE[:5])
            await writer.drain()
            writer.write(WIRE[5:] + WIRE)
            await writer.drain()
            await _until(lambda: len(got) == 2)
            assert got == [PACKET, PACKET]
            # A send is written as one length-prefixed packet and returns without an ACK.
            command = frames.AmPacket(
                dest=0xFFFF, src=0, group=0x22, am_type=0x60, payload=b"\x12\x34\x00\x64"
            )
            await asyncio.wait_for(link.send(command), scaled(5))
            await _until(lambda: len(fake.received) == 1)
            assert fake.received == [sf.encode_packet(command)[1:]]
            counts = link.counters()
            assert counts["frames_out"] == 1
            assert counts["acks"] == 0
            assert counts["frames_in"] == 2
            # The forwarder goes away: the link goes down and comes back when it accepts again.
            writer.close()
            await _until(lambda: link.state is LinkState.DOWN)
            await asyncio.wait_for(fake.clients.get(), scaled(10))
            await link.wait_up(10)
            assert link.counters()["reconnects"] == 1
        finally:
            await link.stop()


async def test_a_peer_that_is_not_a_serialforwarder_is_named() -> None:
    async with forwarder(greeting=b"HTTP/1.1 400\r\n") as fake:
        with pytest.raises(PortUnavailable, match=r"not a TinyOS 2\.x SerialForwarder: it opened with b'HT'"):
            await open_forwarder(f"sf@127.0.0.1:{fake.port}")


async def test_nothing_listening_is_unavailable_naming_the_address() -> None:
    async with forwarder() as fake:
        port = fake.port
    with pytest.raises(PortUnavailable, match=rf"sf@127\.0\.0\.1:{port}"):
        await open_forwarder(f"sf@127.0.0.1:{port}")
