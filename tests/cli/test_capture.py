"""`snapd capture`: recording a real pty, replaying the kept captures, and its usage errors."""

from __future__ import annotations

import argparse
import os
import re
import threading
import tty
from pathlib import Path

import pytest

from snapd.cli import capture as command
from snapd.errors import EXIT_USAGE, SnapdError
from snapd.wire import frames
from snapd.wire import messages as m
from snapd.wire.capture import replay
from tests.fakes.sessions import CAPTURES


def run(argv: list[str]) -> int:
    """The subcommand as ``snapd capture ARGV`` runs it (without building every other command)."""
    parser = argparse.ArgumentParser(prog="snapd capture")
    command.configure(parser)
    return command.execute(parser.parse_args(argv))


def test_replay_prints_frames_drops_and_counters(capsys: pytest.CaptureFixture[str]) -> None:
    assert run(["--replay", str(CAPTURES / "corrupted.jsonl")]) == 0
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
        assert run([os.ttyname(slave), "-o", str(out), "--duration", "1"]) == 0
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
        ([], "needs a serial URL and --output"),
        (["/dev/null"], "needs a serial URL and --output"),
        (["--replay", "x.jsonl", "-o", "y"], "--replay takes only the capture file"),
        (["/dev/x", "-o", "y", "--duration", "0"], "--duration must be positive"),
        (["--replay", "/nonexistent/cap.jsonl"], "/nonexistent/cap.jsonl: cannot read capture"),
        (
            ["serial@/dev/x:mica9", "-o", "/nonexistent/dir/out.jsonl"],
            "/nonexistent/dir/out.jsonl: cannot write",
        ),
    ],
)
def test_usage_errors_are_user_errors_with_exit_2(argv: list[str], message: str) -> None:
    with pytest.raises(SnapdError, match=re.escape(message)) as info:
        run(argv)
    assert info.value.exit_code == EXIT_USAGE


def test_the_command_is_registered() -> None:
    from snapd.cli.main import COMMANDS

    assert "capture" in COMMANDS


def test_recording_a_missing_device_fails_naming_it(tmp_path: Path) -> None:
    with pytest.raises(SnapdError, match=r"cannot open serial port .*ttyGONE"):
        run([str(tmp_path / "ttyGONE"), "-o", str(tmp_path / "out.jsonl"), "--duration", "1"])


def test_replay_says_which_channel_the_reports_were_measured_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """docs/protocol.md section 10: the home channel from a version 2 ANNOUNCE, CONFIGURE(c)
    moves the network, a broadcast SET_PASSIVE(0) sends it home."""
    from snapd.wire.capture import CaptureWriter

    def mote(src: int, message: m.Message) -> bytes:
        return frames.encode_frame(frames.MoteFrame(m.to_packet(message, dest=0, src=src)))

    def host(seq: int, dest: int, message: m.Message) -> bytes:
        return frames.encode_frame(frames.HostFrame(seq, m.to_packet(message, dest=dest, src=0)))

    report = m.RssiReport(5, 0, (m.Exchange(3, 0, -60, -61),))
    path = tmp_path / "channels.jsonl"
    t = iter(float(k) for k in range(100))
    with CaptureWriter(path, clock=lambda: next(t)) as cap:
        cap("rx", mote(2, m.Announce(1, 2, 1, 3000, 15, 0, home_channel=26)))
        cap("rx", mote(2, report))
        cap("tx", host(1, frames.BROADCAST, m.Configure(0x80, 15, 100, 50)))
        cap("rx", mote(2, report))
        cap("tx", host(2, frames.BROADCAST, m.SetPassive(0)))
        cap("rx", mote(2, m.ActiveDone(5, 1, 1, 1)))
    assert run(["--replay", str(path)]) == 0
    lines = [
        line for line in capsys.readouterr().out.splitlines() if "RssiReport" in line or "ActiveDone" in line
    ]
    assert [line.rsplit(" on channel ", 1)[-1] for line in lines] == ["26", "15", "26"]
