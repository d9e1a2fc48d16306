"""Capture and replay: the kept captures in tests/data/captures/, and the file format's errors."""

from __future__ import annotations

import itertools
import json
import random
from pathlib import Path

import pytest

from snapd.errors import InputFileError
from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.capture import CaptureWriter, Chunk, Event, read_capture, replay
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from tests.fakes.harness import FakeOpener
from tests.fakes.sessions import CAPTURES, corrupt, record_round

KEPT = sorted(CAPTURES.glob("*.jsonl"))


def _messages(frames_in: list[frames.Frame]) -> list[tuple[int, m.Message]]:
    out = []
    for frame in frames_in:
        if isinstance(frame, frames.HostFrame | frames.MoteFrame):
            out.append((frame.packet.src, m.from_packet(frame.packet)))
    return out


def test_the_kept_captures_are_there() -> None:
    assert {p.name for p in KEPT} >= {"round.jsonl", "unplug.jsonl", "corrupted.jsonl"}


@pytest.mark.parametrize("path", KEPT, ids=lambda p: p.name)
def test_every_kept_capture_replays(path: Path) -> None:
    result = replay(path)
    assert result.of("rx")
    assert result.events[0].event == "up"
    # Stop-and-wait: every host frame is acknowledged, in order, before the next one is written.
    tx_seqs = [f.seq for f in result.of("tx") if isinstance(f, frames.HostFrame)]
    ack_seqs = [f.seq for f in result.of("rx") if isinstance(f, frames.AckFrame)]
    if path.name != "corrupted.jsonl":
        assert ack_seqs == tx_seqs
        assert result.stats["rx"].dropped == {}
    assert all((b - a) % 256 == 1 for a, b in itertools.pairwise(tx_seqs))


def test_the_round_capture_holds_a_whole_round() -> None:
    msgs = _messages(replay(CAPTURES / "round.jsonl").of("rx"))
    assert [src for src, msg in msgs if isinstance(msg, m.Announce)] == [1, 2, 3]
    reports = [msg for src, msg in msgs if isinstance(msg, m.RssiReport)]
    assert sum(len(r.exchanges) for r in reports) == 6  # node 2 active, 2 peers x 3 polls
    assert [msg for _, msg in msgs if isinstance(msg, m.ActiveDone)] == [m.ActiveDone(1, 6, 6, 2)]


def test_the_corrupted_capture_loses_exactly_the_damaged_frame() -> None:
    clean = replay(CAPTURES / "round.jsonl")
    damaged = replay(CAPTURES / "corrupted.jsonl")
    assert damaged.stats["rx"].dropped == {"bad_crc": 2, "too_long": 1, "too_short": 1}
    assert damaged.stats["rx"].resyncs == 1
    lost = [f for f in clean.of("rx") if f not in damaged.of("rx")]
    assert len(lost) == 1  # the frame with the flipped bit; the noise around the others cost nothing
    assert len(damaged.of("rx")) == len(clean.of("rx")) - 1
    assert "bad CRC: expected" in damaged.errors[0][2]


def test_the_unplug_capture_resumes_after_the_reconnect() -> None:
    result = replay(CAPTURES / "unplug.jsonl")
    assert [e.event for e in result.events] == ["up", "down", "up", "down"]
    assert "read error" in result.events[1].reason
    rounds = [msg.round for _, msg in _messages(result.of("rx")) if isinstance(msg, m.ActiveDone)]
    assert rounds == list(range(1, 9))


async def test_a_recorded_session_replays_to_what_the_link_saw(tmp_path: Path) -> None:
    path = tmp_path / "session.jsonl"
    await record_round(path)
    again = replay(path)
    kept = replay(CAPTURES / "round.jsonl")
    # The same scripted session, seeded the same way, decodes to the same frames as the kept one.
    assert [r.frame for r in again.decoded] == [r.frame for r in kept.decoded]
    corrupt(path, tmp_path / "bad.jsonl")
    assert replay(tmp_path / "bad.jsonl").stats["rx"].dropped == {"bad_crc": 2, "too_long": 1, "too_short": 1}


async def test_the_writer_is_a_link_tap(tmp_path: Path) -> None:
    path = tmp_path / "tap.jsonl"
    clock = iter(range(100, 200))
    with CaptureWriter(path, source="unit", clock=lambda: float(next(clock))) as capture:
        link = SerialLink(FakeOpener(), rng=random.Random(1), tap=capture)
        client = RelayClient(link, passive_on_up=False)
        await client.start()
        await link.start()
        await link.wait_up(5)
        assert await client.set_passive(0, dest=2) == {2: m.AckStatus.OK}
        await client.stop()
        await link.stop()
    records = list(read_capture(path))
    assert all(isinstance(r, Chunk) for r in records)
    assert [r.t for r in records] == sorted(r.t for r in records)
    assert [r.direction for r in records if isinstance(r, Chunk)][:2] == ["tx", "rx"]


def _write(path: Path, *lines: object) -> Path:
    path.write_text("".join((x if isinstance(x, str) else json.dumps(x)) + "\n" for x in lines))
    return path


HEADER = {"format": "snapd-capture", "version": 1}


@pytest.mark.parametrize(
    ("lines", "where", "problem"),
    [
        ((), ":1", "empty capture"),
        (({"format": "pcap"},), ":1: field 'format'", "not a snapd capture"),
        (({"format": "snapd-capture", "version": 2},), ":1: field 'version'", "version 2 unsupported"),
        ((HEADER, "{oops"), ":2", "not JSON"),
        ((HEADER, "[1, 2]"), ":2", "must be a JSON object"),
        ((HEADER, {"dir": "rx", "hex": "7e"}), ":2: field 't'", "timestamp"),
        ((HEADER, {"t": 1, "dir": "up", "hex": "7e"}), ":2: field 'dir'", "rx or tx"),
        ((HEADER, {"t": 1, "dir": "rx", "hex": "7g"}), ":2: field 'hex'", "hex digits"),
        ((HEADER, {"t": 1, "event": 3}), ":2: field 'event'", "string"),
    ],
)
def test_malformed_captures_name_file_line_and_field(
    tmp_path: Path, lines: tuple[object, ...], where: str, problem: str
) -> None:
    path = _write(tmp_path / "bad.jsonl", *lines)
    with pytest.raises(InputFileError) as info:
        replay(path)
    assert str(info.value).startswith(f"{path}{where}: ")
    assert problem in str(info.value)


def test_a_missing_capture_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="cannot read capture"):
        list(read_capture(tmp_path / "nope.jsonl"))


def test_events_reset_the_decoder(tmp_path: Path) -> None:
    ack = frames.encode_frame(frames.AckFrame(5)).hex()
    path = _write(
        tmp_path / "c.jsonl",
        HEADER,
        {"t": 1, "event": "up"},
        {"t": 2, "dir": "rx", "hex": "7e4305"},  # a frame cut off by the unplug
        {"t": 3, "event": "down", "reason": "read error"},
        {"t": 4, "event": "up"},
        {"t": 5, "dir": "rx", "hex": ack},
    )
    result = replay(path)
    assert result.of("rx") == [frames.AckFrame(5)]
    assert result.stats["rx"].dropped == {}
    assert result.events[1] == Event(3.0, "down", "read error")
