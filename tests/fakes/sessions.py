"""Scripted sessions against the fake relay, recorded as captures (tests/data/captures/).

``python -m tests.fakes.sessions`` re-records the kept captures; the replay tests check what they
must contain, so a re-recording that changes the traffic fails them.
"""

from __future__ import annotations

import asyncio
import json
import random
import tempfile
from pathlib import Path

from snapd.wire import messages as m
from snapd.wire.capture import CaptureWriter
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.harness import FakeOpener, wait_until
from tests.fakes.pty import PtyRelay

CAPTURES = Path(__file__).resolve().parent.parent / "data" / "captures"


async def record_round(path: Path) -> None:
    """SET_PASSIVE(0) on link-up, DISCOVER, CONFIGURE, node 2 active for 3 polls, SET_PASSIVE."""
    with CaptureWriter(path, source="fake relay, nodes 1-3") as capture:
        link = SerialLink(FakeOpener(), rng=random.Random(2026), tap=capture)
        link.on_state(lambda e: capture.mark(e.state.value, e.reason))
        client = RelayClient(link, broadcast_window_s=0.05, rng=random.Random(7))
        done: list[m.ActiveDone] = []
        client.subscribe(lambda src, msg: done.append(msg) if isinstance(msg, m.ActiveDone) else None)
        await client.start()
        await link.start()
        try:
            await wait_until(lambda: client.counters()["answers"] >= 3)  # the link-up SET_PASSIVE(0)
            await client.discover(window_s=0.05, backoff_ms=200)
            await client.configure(m.Configure(9, 0, 100, 50), expected=(1, 2, 3))
            await client.set_active(2, m.SetActive(1, 3, 1, 3, 0))
            await wait_until(lambda: bool(done))
            await client.set_passive(1, dest=2)
        finally:
            await client.stop()
            await link.stop()


async def record_unplug(path: Path) -> None:
    """Reports over a real pty, the cable pulled, a new pty behind the same path, more reports."""
    with tempfile.TemporaryDirectory() as tmp, CaptureWriter(path, source="pty behind a symlink") as capture:
        pty = PtyRelay(Path(tmp) / "ttyRELAY", node_ids=(1, 2, 3))
        pty.plug()
        link = SerialLink(str(pty.path), reconnect_min_s=0.01, rng=random.Random(9), tap=capture)
        link.on_state(lambda e: capture.mark(e.state.value, e.reason))
        client = RelayClient(link, passive_on_up=False)
        seen: list[int] = []
        client.subscribe(lambda src, msg: seen.append(msg.round) if isinstance(msg, m.ActiveDone) else None)
        await client.start()
        await link.start()
        try:
            await link.wait_up(5)
            for r in range(1, 6):
                pty.relay.emit(3, m.ActiveDone(r, 4, 4, 2))
            await wait_until(lambda: len(seen) == 5)
            pty.unplug()
            await wait_until(lambda: link.counters()["link_downs"] == 1)
            pty.plug()
            await link.wait_up(5)
            for r in range(6, 9):
                pty.relay.emit(3, m.ActiveDone(r, 4, 4, 2))
            await wait_until(lambda: len(seen) == 8)
            await client.set_passive(0, dest=3)
        finally:
            await client.stop()
            await link.stop()
            pty.unplug()


def corrupt(source: Path, target: Path) -> None:
    """The round capture with line noise: a flipped bit, junk, a run with no sync, a cut frame."""
    lines = source.read_text(encoding="utf-8").splitlines()
    out = [lines[0]]
    rx_seen = 0
    for line in lines[1:]:
        record = json.loads(line)
        if record.get("dir") == "rx":
            rx_seen += 1
            data = bytearray.fromhex(record["hex"])
            if rx_seen == 5:
                data[4] ^= 0x10  # a flipped bit inside the fifth frame from the relay: bad CRC
            elif rx_seen == 8:
                data = bytearray(b"\x00\xff line noise \x13") + data
            elif rx_seen == 11:
                data = bytearray(b"\x7e" + b"\x55" * 90) + data  # longer than any legal frame
            elif rx_seen == 14:
                data = bytearray(b"\x7e\x45\x00") + data  # the start of a frame, cut off
            record["hex"] = data.hex()
        out.append(json.dumps(record, separators=(",", ":")))
    target.write_text("\n".join(out) + "\n", encoding="utf-8")


async def main() -> None:
    CAPTURES.mkdir(parents=True, exist_ok=True)
    await record_round(CAPTURES / "round.jsonl")
    await record_unplug(CAPTURES / "unplug.jsonl")
    corrupt(CAPTURES / "round.jsonl", CAPTURES / "corrupted.jsonl")


if __name__ == "__main__":
    asyncio.run(main())
