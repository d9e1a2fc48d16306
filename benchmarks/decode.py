"""Frame decoding throughput on a mixed serial stream, on one core.

The stream mixes valid mote frames carrying real messages (RSSI_REPORTs, ACKs, ANNOUNCEs,
ACTIVE_DONEs), relay ACK frames, line noise, frames with a corrupted CRC, and cut-off frames, in
a seeded random order. It is fed to ``FrameDecoder`` in reads of a fixed size, as the link does.
Target (issue 2): at least 100x the Mica2 serial line (57600 baud, about 5.8 kB/s), >= 0.6 MB/s.

Run: ``python -m benchmarks.decode [--mbytes 8] [--chunk 256] [--repeat 5] [--messages]``
"""

from __future__ import annotations

import argparse
import contextlib
import random
import time

from snapd.wire import frames
from snapd.wire import messages as m

TARGET_MB_S = 0.6


def _valid(rng: random.Random) -> bytes:
    kind = rng.random()
    if kind < 0.1:
        return frames.encode_frame(frames.AckFrame(rng.randrange(256)))
    src = rng.randrange(1, 40)
    message: m.Message
    if kind < 0.7:
        exchanges = tuple(
            m.Exchange(
                rng.randrange(1, 40), rng.randrange(100), rng.randrange(-95, -30), rng.randrange(-95, -30)
            )
            for _ in range(rng.randrange(1, 4))
        )
        message = m.RssiReport(rng.randrange(1, 65536), rng.randrange(256), exchanges)
    elif kind < 0.85:
        message = m.Ack(m.AmType.SET_ACTIVE, rng.randrange(65536), 0)
    elif kind < 0.95:
        message = m.Announce(rng.randrange(65536), 1, 1, rng.randrange(2500, 3300), 15, 0)
    else:
        message = m.ActiveDone(rng.randrange(65536), 40, 38, 13)
    return frames.encode_frame(frames.MoteFrame(m.to_packet(message, dest=0, src=src)))


def mixed_stream(size: int, seed: int = 1) -> tuple[bytes, int]:
    """About ``size`` bytes of mixed traffic, and how many valid frames it holds."""
    rng = random.Random(seed)
    parts: list[bytes] = []
    total = valid = 0
    while total < size:
        roll = rng.random()
        if roll < 0.80:
            part = _valid(rng)
            valid += 1
        elif roll < 0.90:
            good = bytearray(_valid(rng))
            good[rng.randrange(1, len(good) - 1)] ^= 1 << rng.randrange(8)  # usually a bad CRC
            part = bytes(good)
        elif roll < 0.95:
            part = rng.randbytes(rng.randrange(1, 40))  # line noise, syncs included by chance
        else:
            whole = _valid(rng)
            part = whole[: rng.randrange(2, len(whole) - 1)]  # a frame cut off before its end
        parts.append(part)
        total += len(part)
    return b"".join(parts), valid


def decode_all(stream: bytes, chunk: int, with_messages: bool) -> tuple[int, frames.DecoderStats]:
    decoder = frames.FrameDecoder()
    count = 0
    for start in range(0, len(stream), chunk):
        for frame in decoder.feed(stream[start : start + chunk]):
            count += 1
            if with_messages and isinstance(frame, frames.MoteFrame):
                with contextlib.suppress(m.MessageError):
                    m.from_packet(frame.packet)
    return count, decoder.stats


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mbytes", type=float, default=8.0, help="stream size in MB (default 8)")
    parser.add_argument("--chunk", type=int, default=256, help="bytes per read (default 256)")
    parser.add_argument("--repeat", type=int, default=5, help="runs; the best is reported (default 5)")
    parser.add_argument("--messages", action="store_true", help="also decode each frame's message")
    args = parser.parse_args()
    stream, valid = mixed_stream(int(args.mbytes * 1e6))
    best = float("inf")
    decoded = 0
    stats = frames.DecoderStats()
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        decoded, stats = decode_all(stream, args.chunk, args.messages)
        best = min(best, time.perf_counter() - t0)
    mb_s = len(stream) / best / 1e6
    print(f"stream: {len(stream) / 1e6:.2f} MB, {valid} valid frames, reads of {args.chunk} bytes")
    print(f"decoded {decoded} frames; dropped {dict(sorted(stats.dropped.items()))}, resyncs {stats.resyncs}")
    print(f"best of {args.repeat}: {best:.3f} s = {decoded / best:,.0f} frames/s, {mb_s:.2f} MB/s")
    verdict = "meets" if mb_s >= TARGET_MB_S else "MISSES"
    print(f"{verdict} the target of {TARGET_MB_S} MB/s ({mb_s / 0.00576:.0f}x a 57600-baud line)")


if __name__ == "__main__":
    main()
