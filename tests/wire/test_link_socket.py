"""SerialLink over socket:// (ser2net): a fake relay behind a TCP server on 127.0.0.1."""

from __future__ import annotations

import asyncio
import random

from snapd.wire import messages as m
from snapd.wire.link import LinkState, SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.harness import wait_until
from tests.fakes.relay import FakeRelay


class Ser2Net:
    """A TCP server that puts a FakeRelay behind every connection, as ser2net does a port."""

    def __init__(self) -> None:
        self.writers: list[asyncio.StreamWriter] = []
        self.relays: list[FakeRelay] = []
        self.server: asyncio.Server | None = None

    async def start(self) -> int:
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        port: int = self.server.sockets[0].getsockname()[1]
        return port

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        relay = FakeRelay(send=writer.write, node_ids=(1, 2))
        self.relays.append(relay)
        self.writers.append(writer)
        while data := await reader.read(4096):
            relay.feed(data)
        writer.close()

    def drop_clients(self) -> None:
        for writer in self.writers:
            writer.close()

    async def stop(self) -> None:
        self.drop_clients()
        if self.server is not None:
            self.server.close()
            await self.server.wait_closed()


async def test_a_round_trip_and_a_reconnect_over_socket() -> None:
    ser2net = Ser2Net()
    port = await ser2net.start()
    link = SerialLink(f"socket://127.0.0.1:{port}", reconnect_min_s=0.01, rng=random.Random(4))
    client = RelayClient(link, passive_on_up=False, answer_timeout_s=2)
    await client.start()
    await link.start(fail_fast=True)
    try:
        await link.wait_up(5)
        assert await client.set_passive(0, dest=2) == {2: m.AckStatus.OK}
        ser2net.drop_clients()  # ser2net restarted, or the network blinked
        await wait_until(lambda: link.counters()["link_downs"] == 1)
        await wait_until(lambda: link.state is LinkState.UP)
        assert await client.set_passive(0, dest=1) == {1: m.AckStatus.OK}
        assert len(ser2net.relays) == 2
        assert ser2net.relays[1].acted == [(1, m.SetPassive(0))]
        assert link.counters()["reconnects"] == 1
    finally:
        await client.stop()
        await link.stop()
        await ser2net.stop()
