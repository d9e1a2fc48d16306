"""Record raw serial traffic to JSON lines, and replay a recording through the frame decoder.

A capture file holds one JSON object per line:

- first, a header: ``{"format": "snapd-capture", "version": 1, "source": "..."}``;
- raw bytes as they crossed the port: ``{"t": 1765530000.123456, "dir": "rx", "hex": "7e45..."}``
  (``rx``: from the relay; ``tx``: to the relay; ``t`` in seconds since the epoch);
- link events: ``{"t": ..., "event": "up"}`` / ``{"t": ..., "event": "down", "reason": "..."}``. A
  replay starts both decoders afresh at every ``up``, as the link does on every open.

``CaptureWriter`` is a ``SerialLink`` tap (``SerialLink(url, tap=writer)``); ``replay`` feeds a
file back through ``FrameDecoder`` exactly as the link would have decoded it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self

from snapd.errors import InputFileError
from snapd.wire import frames

FORMAT = "snapd-capture"
VERSION = 1
DIRECTIONS = ("rx", "tx")


@dataclass(frozen=True, slots=True)
class Chunk:
    """Bytes that crossed the port in one read or write."""

    t: float
    direction: str
    data: bytes


@dataclass(frozen=True, slots=True)
class Event:
    """The link went up or down."""

    t: float
    event: str
    reason: str = ""


Record = Chunk | Event


class CaptureWriter:
    """Appends traffic to a capture file; call it as ``writer(direction, data)`` (a link tap)."""

    def __init__(self, path: str | Path, *, source: str = "", clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        self._file: IO[str] = self.path.open("w", encoding="utf-8")
        self._write({"format": FORMAT, "version": VERSION, "source": source})

    def __call__(self, direction: str, data: bytes) -> None:
        if direction not in DIRECTIONS:
            raise ValueError(f"capture direction must be rx or tx, not {direction!r}")
        self._write({"t": round(self._clock(), 6), "dir": direction, "hex": data.hex()})

    def mark(self, event: str, reason: str = "") -> None:
        """Record a link event (``up`` or ``down``)."""
        record: dict[str, Any] = {"t": round(self._clock(), 6), "event": event}
        if reason:
            record["reason"] = reason
        self._write(record)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _write(self, record: dict[str, Any]) -> None:
        # One line per record, flushed: a capture cut short by a crash is still readable.
        self._file.write(json.dumps(record, separators=(",", ":")) + "\n")
        self._file.flush()


def read_capture(path: str | Path) -> Iterator[Record]:
    """The records of a capture file; InputFileError naming the file, line and field if malformed."""
    name = str(path)
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(name, f"cannot read capture: {err}") from err
    if not lines:
        raise InputFileError(name, "empty capture (no header line)", line=1)
    header = _json(name, 1, lines[0])
    if header.get("format") != FORMAT:
        raise InputFileError(
            name, f"not a snapd capture (format should be {FORMAT!r})", line=1, field="format"
        )
    if header.get("version") != VERSION:
        raise InputFileError(
            name, f"capture version {header.get('version')!r} unsupported", line=1, field="version"
        )
    for number, line in enumerate(lines[1:], start=2):
        if line.strip():
            yield _record(name, number, _json(name, number, line))


def _json(name: str, number: int, line: str) -> dict[str, Any]:
    try:
        value = json.loads(line)
    except json.JSONDecodeError as err:
        raise InputFileError(name, f"not JSON: {err.msg}", line=number) from err
    if not isinstance(value, dict):
        raise InputFileError(name, "each line must be a JSON object", line=number)
    return value


def _record(name: str, number: int, obj: dict[str, Any]) -> Record:
    t = obj.get("t")
    if not isinstance(t, int | float) or isinstance(t, bool):
        raise InputFileError(name, "missing or non-numeric timestamp", line=number, field="t")
    if "event" in obj:
        event = obj["event"]
        if not isinstance(event, str):
            raise InputFileError(name, "event must be a string", line=number, field="event")
        return Event(float(t), event, str(obj.get("reason", "")))
    direction = obj.get("dir")
    if direction not in DIRECTIONS:
        raise InputFileError(name, f"dir must be rx or tx, not {direction!r}", line=number, field="dir")
    text = obj.get("hex")
    try:
        data = bytes.fromhex(text) if isinstance(text, str) else None
    except ValueError:
        data = None
    if data is None:
        raise InputFileError(name, "hex must be a string of hex digits", line=number, field="hex")
    return Chunk(float(t), str(direction), data)


@dataclass(frozen=True, slots=True)
class ReplayedFrame:
    t: float
    direction: str
    frame: frames.Frame


@dataclass
class Replay:
    """What a capture decodes to: every frame in order, and each direction's decoder counters."""

    decoded: list[ReplayedFrame] = field(default_factory=list)
    stats: dict[str, frames.DecoderStats] = field(default_factory=dict)
    events: list[Event] = field(default_factory=list)
    errors: list[tuple[float, str, str]] = field(default_factory=list)
    """(t, direction, what was wrong) for every frame dropped."""

    def of(self, direction: str) -> list[frames.Frame]:
        return [r.frame for r in self.decoded if r.direction == direction]


def replay(path: str | Path, *, mtu: int = frames.DEFAULT_MTU) -> Replay:
    """Decode a capture as the link would have; raises InputFileError for a malformed file."""
    result = Replay()
    now = {"t": 0.0}

    def decoder_for(direction: str) -> frames.FrameDecoder:
        def on_error(err: frames.FrameError, raw: bytes) -> None:
            result.errors.append((now["t"], direction, str(err)))

        return frames.FrameDecoder(mtu, on_error=on_error)

    decoders = {d: decoder_for(d) for d in DIRECTIONS}
    result.stats = {d: dec.stats for d, dec in decoders.items()}
    for record in read_capture(path):
        now["t"] = record.t
        if isinstance(record, Event):
            result.events.append(record)
            if record.event == "up":
                for dec in decoders.values():
                    dec.reset()
            continue
        for frame in decoders[record.direction].feed(record.data):
            result.decoded.append(ReplayedFrame(record.t, record.direction, frame))
    return result
