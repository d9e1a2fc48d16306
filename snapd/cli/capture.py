"""`snapd capture`: record a serial port's raw traffic to JSON lines, or replay a recording.

``snapd capture URL -o FILE [--duration S]`` listens on the port (it sends nothing) and records
every byte it reads, with link events, until the duration is over or it is interrupted.
``snapd capture --replay FILE`` decodes a recording as snapd's link would and prints one line
per frame and per dropped frame, then the counters.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from typing import TextIO

from snapd.errors import UsageError
from snapd.wire import CaptureWriter, Replay, SerialLink, frames, replay
from snapd.wire import messages as m


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("url", nargs="?", help="serial URL to record (a device, socket://, serial@PORT:BAUD)")
    parser.add_argument("-o", "--output", help="capture file to write (JSON lines)")
    parser.add_argument(
        "--duration", type=float, default=None, help="seconds to record (default: until Ctrl-C)"
    )
    parser.add_argument("--replay", metavar="FILE", help="decode and print a capture instead of recording")
    parser.add_argument(
        "--mtu", type=int, default=frames.DEFAULT_MTU, help="largest payload accepted (default 28)"
    )


def execute(args: argparse.Namespace) -> int:
    if args.replay is not None:
        if args.url is not None or args.output is not None:
            raise UsageError("--replay takes only the capture file (no URL, no --output)")
        print_replay(replay(args.replay, mtu=args.mtu), sys.stdout)
        return 0
    if args.url is None or args.output is None:
        raise UsageError("recording needs a serial URL and --output FILE (or use --replay FILE)")
    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be positive, not {args.duration}")
    if args.url.startswith("sf@"):
        raise UsageError(
            f"{args.url}: a SerialForwarder carries packets, not the serial line's frames:"
            " capture the port the forwarder owns instead"
        )
    asyncio.run(record(args.url, args.output, args.duration, args.mtu))
    return 0


async def record(url: str, output: str, duration_s: float | None, mtu: int) -> None:
    """Record ``url`` into ``output`` for ``duration_s`` seconds (None: until cancelled)."""
    try:
        writer = CaptureWriter(output, source=url)
    except OSError as err:
        raise UsageError(f"{output}: cannot write the capture: {err}") from err
    with writer:
        link = SerialLink(url, mtu=mtu, tap=writer)
        link.on_state(lambda event: writer.mark(event.state.value, event.reason))
        await link.start(fail_fast=True)  # a busy or missing port is an error, not a wait
        try:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(duration_s):
                    await asyncio.Event().wait()
        finally:
            await link.stop()


def describe(frame: frames.Frame) -> str:
    """One line for a frame: its kind, addresses and message."""
    if isinstance(frame, frames.AckFrame):
        return f"ACK seq={frame.seq}"
    packet = frame.packet
    head = f"seq={frame.seq} " if isinstance(frame, frames.HostFrame) else ""
    head += f"dest=0x{packet.dest:04x} src=0x{packet.src:04x} group=0x{packet.group:02x}"
    try:
        body = repr(m.from_packet(packet))
    except m.MessageError as err:
        body = f"type=0x{packet.am_type:02x} payload={packet.payload.hex()} ({err})"
    return f"{head} {body}"


class _Channels:
    """Which radio channel the network is on, as the recording shows it (docs/protocol.md
    section 10): a version 2 ANNOUNCE names the home channel, CONFIGURE(c) moves the network to
    c, a broadcast SET_PASSIVE(0) sends it home. Unknown (None) on a version 1 network."""

    def __init__(self) -> None:
        self.home: int | None = None
        self.now: int | None = None

    def see(self, frame: frames.Frame) -> int | None:
        """The channel of this frame's measurements (for reports), after following it."""
        if isinstance(frame, frames.AckFrame):
            return None
        try:
            message = m.from_packet(frame.packet)
        except m.MessageError:
            return None
        if isinstance(message, m.Announce) and message.home_channel is not None:
            self.home = message.home_channel
            self.now = self.now or message.home_channel
        elif isinstance(frame, frames.HostFrame) and isinstance(message, m.Configure) and message.channel:
            self.now = message.channel
        elif (
            isinstance(frame, frames.HostFrame)
            and isinstance(message, m.SetPassive)
            and message.round == 0
            and frame.packet.dest == frames.BROADCAST
        ):
            self.now = self.home
        elif isinstance(message, m.RssiReport | m.ActiveDone):
            return self.now
        return None


def print_replay(result: Replay, out: TextIO) -> None:
    channels = _Channels()
    lines: list[tuple[float, str]] = []
    for r in sorted(result.decoded, key=lambda record: record.t):
        channel = channels.see(r.frame)
        suffix = f" on channel {channel}" if channel is not None else ""
        lines.append((r.t, f"{r.direction} {describe(r.frame)}{suffix}"))
    lines += [(t, f"{direction} DROP {what}") for t, direction, what in result.errors]
    lines += [(e.t, f"-- link {e.event}" + (f" ({e.reason})" if e.reason else "")) for e in result.events]
    for t, text in sorted(lines, key=lambda item: item[0]):
        out.write(f"{t:.6f} {text}\n")
    for direction, stats in result.stats.items():
        dropped = ", ".join(f"{k} {v}" for k, v in sorted(stats.dropped.items())) or "none"
        out.write(
            f"{direction}: {stats.frames} frames, {stats.bytes_in} bytes, dropped: {dropped}, "
            f"resyncs {stats.resyncs}\n"
        )
