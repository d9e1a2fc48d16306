"""`snapd capture`: recording a real pty, replaying the kept captures, and its usage errors."""

from __future__ import annotations

import os
import threading
import tty
from pathlib import Path

import pytest

from snapd import frames
from snapd import messages as m
from snapd.capture import replay
from snapd.cli import main
from tests.fakes.sessions import CAPTURES


def test_replay_prints_frames_drops_and_counters(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["capture", "--replay", str(CAPTURES / "corrupted.jsonl")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert any(" rx DROP bad CRC: expected 0x" in line for line in out)
    assert any(" rx DROP frame too long" in line for line in out)
    assert any("tx seq=" in line and "SetActive(round=1, polls=3" in line for line in out)
    assert any("-- link up (opened)" in line for line in out)
    assert out[-2].startswith("rx: 18 frames")
    assert "dropped: bad_crc 2, too_long 1, too_short 1" in out[-2]
    assert out[-1].startswith("tx: 5 frames")


def test_recording_a_pty(tmp_path: Path) -> None:
    master, slave = os.openpty()
    tty.setraw(slave)
    sent = [frames.MoteFrame(m.to_packet(m.ActiveDone(r, 1, 1, 1), dest=0, src=4)) for r in (1, 2, 3)]
    burst = b"".join(frames.encode_frame(f) for f in sent)
    stop = threading.Event()

    def relay() -> None:
        # Opening the port flushes what was waiting, so the "relay" keeps talking until the end.
        while not stop.wait(0.02):
            os.write(master, burst)

    talker = threading.Thread(target=relay)
    talker.start()
    out = tmp_path / "rec.jsonl"
    try:
        assert main(["capture", os.ttyname(slave), "-o", str(out), "--duration", "0.3"]) == 0
    finally:
        stop.set()
        talker.join()
        os.close(master)
        os.close(slave)
    result = replay(out)
    got = result.of("rx")
    assert got
    assert got == (sent * len(got))[: len(got)]  # whole bursts, in order, from the first frame
    assert result.stats["rx"].dropped == {}
    assert result.of("tx") == []  # a recorder never sends
    assert [e.event for e in result.events] == ["up", "down"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["capture"], "needs a serial URL and --output"),
        (["capture", "/dev/null"], "needs a serial URL and --output"),
        (["capture", "--replay", "x.jsonl", "-o", "y"], "--replay takes only the capture file"),
        (["capture", "/dev/x", "-o", "y", "--duration", "0"], "--duration must be positive"),
        (["capture", "--replay", "/nonexistent/cap.jsonl"], "/nonexistent/cap.jsonl: cannot read capture"),
    ],
)
def test_usage_errors_exit_2_with_one_line(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err
    assert "Traceback" not in err
