"""Mutation fuzzing of every input snapd parses: frames, measurements CSV, calibration TOML, config,
the API's JSON bodies (deep and wide ones among the seeds).

Each target takes bytes. Inputs are generated from a seeded random source: valid seeds (built
here from the project's own writers), mutated 1 to 6 times each (bit flips, special bytes,
inserted and deleted runs, duplicated runs, splices of two inputs, inserted tokens), plus fresh
random bytes now and then. A target passes when

- no exception escapes other than the user-facing error it documents (``allowed``),
- no input takes longer than ``hang_s`` of CPU time (a profiling interval timer interrupts it:
  that is a hang; CPU time, so that a busy machine's wait for a core is not counted), nor
  ``WALL_FACTOR`` times that in wall time (a backstop for an input that blocks),
- memory stays bounded: memory after the run is within ``memory_slack`` bytes of what it was
  after the first tenth: traced Python memory (tracemalloc) when ``trace_memory``, else the
  process's resident set (cheaper, for the long runs).
"""

from __future__ import annotations

import contextlib
import os
import random
import resource
import signal
import tempfile
import time
import traceback
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType

from snapd.config import load_settings
from snapd.errors import ConfigError, InputFileError
from snapd.estimator import Calibration, NodeCalibration
from snapd.formats import (
    anchor_problem,
    calibration_from_dict,
    calibration_to_toml,
    parse_calibration_toml,
    read_measurements_csv,
)
from snapd.http import bodies, schemas
from snapd.wire import frames, messages

SPECIAL_BYTES = (0x00, 0x7E, 0x7D, 0x5E, 0x5D, 0x44, 0x45, 0x43, 0xFF, 0x80, 0x0A, 0x0D, 0x22, 0x2C)
TOKENS = (
    b",", b"\n", b"\r\n", b'"', b"=", b"[", b"]", b"[[", b"{", b"}", b".", b"-", b"#", b"'''",
    b"nan", b"inf", b"-inf", b"1e999", b"-0", b"0x7f", b"9" * 40, b"true", b"\x00", b"\xff\xfe",
    b"\xe2\x80\xae", b"tx", b"rx", b"rssi", b"kind", b"adc", b"dbm", b"nodes", b"calibration",
    b"[calibration.nodes.5]", b"[serial]", b"[http]", b"listen", b"api_token", b"url", b"sim://",
    b"2000-01-01T00:00:00Z", b"  ",
)  # fmt: skip


class Hang(Exception):
    """An input ran past the per-input time limit."""


WALL_FACTOR = 30.0
"""The wall-time backstop, in multiples of ``hang_s``: a parser spinning burns CPU and trips the
CPU timer; one blocked (waiting for ever) burns none, and this catches it."""


@dataclass
class Target:
    name: str
    run: Callable[[bytes], object]
    allowed: tuple[type[BaseException], ...]
    seeds: list[bytes]
    once: list[bytes] = field(default_factory=list)
    """Inputs run once at the start but never mutated (too large to breed: a megabyte each)."""


@dataclass
class FuzzResult:
    target: str
    inputs: int = 0
    rejected: int = 0
    """Inputs refused with the documented error (the rest were accepted)."""
    escapes: int = 0
    first_escape: str = ""
    hangs: int = 0
    slowest_s: float = 0.0
    wall_s: float = 0.0
    memory: str = "tracemalloc"
    traced_start: int = 0
    traced_end: int = 0
    max_rss: int = 0
    errors_seen: dict[str, int] = field(default_factory=dict)

    @property
    def growth(self) -> int:
        return self.traced_end - self.traced_start

    def problems(self, memory_slack: int) -> list[str]:
        out = []
        if self.escapes:
            out.append(f"{self.escapes} exceptions escaped, first: {self.first_escape}")
        if self.hangs:
            out.append(f"{self.hangs} inputs hung")
        if self.growth > memory_slack:
            out.append(f"traced memory grew by {self.growth} bytes")
        return out


# -- the targets -----------------------------------------------------------------------------


def _frame_seeds() -> list[bytes]:
    payloads: list[messages.Message] = [
        messages.RssiReport(
            round=7,
            report_seq=1,
            exchanges=(messages.Exchange(peer=2, seq=3, rssi_at_active=-60, rssi_at_peer=-61),),
        ),
        messages.Announce(nonce=9, fw_version=1, rssi_kind=0, battery_mv=3000, tx_power=15, flags=0),
        messages.ActiveDone(round=7, polls_sent=20, replies=19, reports=7),
    ]
    out = [
        frames.encode_frame(frames.MoteFrame(packet=messages.to_packet(m, dest=0, src=3))) for m in payloads
    ]
    out.append(frames.encode_frame(frames.AckFrame(seq=0x11)))
    out.append(
        frames.encode_frame(
            frames.HostFrame(
                seq=0x7E, packet=messages.to_packet(messages.SetPassive(round=0x7D7E), dest=0xFFFF, src=0)
            )
        )
    )
    return [b"".join(out), *out]


def _feed_frames(data: bytes) -> object:
    """The streaming decoder (never raises) in two chunks, then every frame's message decoded."""
    decoder = frames.FrameDecoder()
    cut = len(data) // 3
    got = decoder.feed(data[:cut]) + decoder.feed(data[cut:])
    for f in got:
        if isinstance(f, frames.MoteFrame | frames.HostFrame):
            with contextlib.suppress(messages.MessageError):
                messages.from_packet(f.packet)
    if data:
        with contextlib.suppress(frames.FrameError):
            frames.parse_frame(frames.unescape(data.strip(b"\x7e")))
    return got


def _csv_seeds() -> list[bytes]:
    rows = [
        "tx,rx,rssi",
        "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power\n1,2,-61.5,3,4,1700000000.25,dbm,3000,15\n"
        "2,1,-60,3,4,1700000000.5,adc,2950,15\n",
        "tx,rx,rssi\n1,2,-70\n2,3,-71.25\n3,1,-65\n",
        'RSSI,TX,RX,extra\n-50,1,2,x\n\n-51,2,1,"quoted, cell"\n',
    ]
    return [r.encode() for r in rows]


def _config_seeds() -> list[bytes]:
    text = (Path(__file__).resolve().parents[2] / "config" / "snapd.toml").read_text(encoding="utf-8")
    active = "\n".join(
        line[2:] if line.startswith("# ") and "=" in line else line for line in text.splitlines()
    )
    small = (
        '[serial]\nurl = "sim://paper-exp1?time_scale=20"\nack_timeout_s = 0.1\n[http]\n'
        'listen = "127.0.0.1:8080"\napi_token = "t"\nmax_body_bytes = 2048\n[round]\npolls = 5\n'
    )
    return [text.encode(), active.encode(), small.encode(), b""]


def _calibration_seeds() -> list[bytes]:
    cal = Calibration(
        unit="dbm",
        a=-23.0,
        b=1.0,
        c=-37.7,
        sigma_db=3.9,
        nodes={5: NodeCalibration(c=-41.0, tx_offset_db=6.0)},
    )
    adc = Calibration(unit="adc", a=40.0, b=0.5, c=300.0, sigma_db=9.0, nodes={})
    return [calibration_to_toml(cal).encode(), calibration_to_toml(adc, comment="fit").encode()]


class Scratch:
    """One scratch file for the file-reading targets (on tmpfs when there is one)."""

    def __init__(self) -> None:
        base = "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None
        fd, name = tempfile.mkstemp(prefix="snapd-fuzz-", dir=base)
        os.close(fd)
        self.path = Path(name)

    def write(self, data: bytes) -> Path:
        self.path.write_bytes(data)
        return self.path

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def _body_seeds() -> list[bytes]:
    """Valid bodies of every JSON endpoint, and the deep and wide ones that once reached the
    parser's recursion limit (100,000 levels: a 500) or would cost their memory first."""
    return [
        b'{"polls": 5, "continuous": false, "give_up": 3}',
        b"{}",
        b'{"unit": "dbm", "a": -23.0, "b": 1.0, "c": -37.7, "sigma_db": 3.9, "nodes": {"5": {"c": -41.0}}}',
        b'[{"id": 1, "x": 0, "y": 0}, {"id": 2, "x": 6, "y": 0}, {"id": 3, "x": 0, "y": 7}]',
        b'{"polls": ' + b"[" * 500 + b"]" * 500 + b"}",  # deep enough, small enough to breed
        b'{"nodes": ' + b'{"1": ' * 200 + b"0" + b"}" * 201,
    ]


def _huge_bodies() -> list[bytes]:
    return [
        b'{"polls": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
        b"[" + b"0," * 500_000 + b"0]",
        b'[{"id": 1, "x": 0, "y": 0}' + b', {"id": 2, "x": 1, "y": 1}' * 120_000 + b"]",
    ]


def _body(data: bytes) -> object:
    """What PUT/POST does with a body: the bounded parse (snapd.http.bodies), the endpoint's
    model, then the one check of a calibration or of anchors."""
    value = bodies.parse_json(data)
    if data.lstrip().startswith(b"["):
        anchors = schemas.AnchorsIn.model_validate(value)
        return anchor_problem({a.id: (a.x, a.y) for a in anchors.root})
    if any(key in data for key in (b'"unit"', b'"nodes"', b'"sigma_db"')):
        cal = schemas.CalibrationIn.model_validate(value)
        return calibration_from_dict(cal.model_dump(exclude_none=True), "body")
    return schemas.RoundIn.model_validate(value)


def make_targets(scratch: Scratch) -> dict[str, Target]:
    def csv(data: bytes) -> object:
        return read_measurements_csv(scratch.write(data))

    def calibration(data: bytes) -> object:
        return parse_calibration_toml(data.decode("utf-8", errors="replace"), "fuzz.toml")

    def config(data: bytes) -> object:
        # Half the inputs also pass a mutated value through an environment override.
        env: dict[str, str] = {}
        if data and data[0] & 1:
            env["SNAPD_HTTP__LISTEN"] = data[-24:].decode("utf-8", errors="replace").replace("\0", "")
        return load_settings(scratch.write(data), env=env)

    return {
        "frames": Target("frames", _feed_frames, (), _frame_seeds()),
        "measurements CSV": Target("measurements CSV", csv, (InputFileError,), _csv_seeds()),
        "calibration TOML": Target("calibration TOML", calibration, (InputFileError,), _calibration_seeds()),
        "config": Target("config", config, (ConfigError,), _config_seeds()),
        # ValueError: what the API answers 400 or 422 (BodyLimit, JSONDecodeError, UnicodeDecodeError
        # and pydantic's ValidationError are all ValueErrors); a RecursionError would escape.
        "JSON bodies": Target(
            "JSON bodies", _body, (ValueError, InputFileError), _body_seeds(), _huge_bodies()
        ),
    }


# -- the mutator -----------------------------------------------------------------------------


def mutate(data: bytes, rng: random.Random, pool: list[bytes]) -> bytes:
    """One to six random edits of ``data``."""
    buf = bytearray(data)
    for _ in range(rng.randint(1, 6)):
        op = rng.randrange(8)
        n = len(buf)
        k = rng.randrange(n + 1)
        if op == 0 and n:
            buf[k % n] ^= 1 << rng.randrange(8)
        elif op == 1 and n:
            buf[k % n] = rng.choice(SPECIAL_BYTES)
        elif op == 2:
            buf[k:k] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 3 and n:
            del buf[k : k + rng.randint(1, 16)]
        elif op == 4 and n:
            j = rng.randrange(n)
            buf[k:k] = buf[j : j + rng.randint(1, 32)]
        elif op == 5:
            other = rng.choice(pool)
            j = rng.randrange(len(other) + 1)
            buf = buf[:k] + other[j:]
        elif op == 6:
            buf[k:k] = rng.choice(TOKENS)
        elif n:
            # A number made extreme: the next digit run replaced.
            buf[k:k] = str(rng.choice([0, -1, 2**31, 2**63, 10**400, -(10**30), 65536, 256])).encode()
    return bytes(buf[:65536])


def _on_alarm(signum: int, frame: FrameType | None) -> None:
    raise Hang


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def fuzz(
    target: Target, inputs: int, *, seed: int = 0, hang_s: float = 2.0, trace_memory: bool = True
) -> FuzzResult:
    """Run ``inputs`` generated inputs through ``target`` (seeded), counting what the rules forbid."""
    rng = random.Random(seed)
    result = FuzzResult(target.name, memory="tracemalloc" if trace_memory else "rss")
    pool = list(target.seeds)
    first = [*target.seeds, *target.once]
    previous = signal.signal(signal.SIGALRM, _on_alarm)
    previous_prof = signal.signal(signal.SIGPROF, _on_alarm)
    started_tracing = trace_memory and not tracemalloc.is_tracing()
    if started_tracing:
        tracemalloc.start(1)

    def memory() -> int:
        return tracemalloc.get_traced_memory()[0] if trace_memory else _rss()

    t0 = time.monotonic()
    try:
        for i in range(inputs):
            if i == inputs // 10:
                result.traced_start = memory()
            r = rng.random()
            if i < len(first):
                data = first[i]
            elif r < 0.03:
                data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 200)))
            else:
                data = mutate(rng.choice(pool), rng, pool)
                if r < 0.10 and len(pool) < 256 and i < inputs // 10:
                    # Mutants breed further mutants; the pool is fixed before memory is first
                    # measured, so that it does not count as growth.
                    pool.append(data)
            start = time.monotonic()
            signal.setitimer(signal.ITIMER_PROF, hang_s)
            signal.setitimer(signal.ITIMER_REAL, hang_s * WALL_FACTOR)
            try:
                target.run(data)
            except Hang:
                result.hangs += 1
            except target.allowed as err:
                result.rejected += 1
                name = type(err).__name__
                result.errors_seen[name] = result.errors_seen.get(name, 0) + 1
            except Exception as err:  # noqa: BLE001 - counting what escapes is the point
                result.escapes += 1
                if not result.first_escape:
                    result.first_escape = (
                        f"{data[:200]!r}: " + "".join(traceback.format_exception_only(type(err), err)).strip()
                    )
            finally:
                signal.setitimer(signal.ITIMER_PROF, 0)
                signal.setitimer(signal.ITIMER_REAL, 0)
            result.slowest_s = max(result.slowest_s, time.monotonic() - start)
            result.inputs += 1
        result.traced_end = memory()
    finally:
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        signal.signal(signal.SIGPROF, previous_prof)
        if started_tracing:
            tracemalloc.stop()
    result.wall_s = time.monotonic() - t0
    result.max_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return result


SHORT_NAMES = {
    "frames": "frames",
    "csv": "measurements CSV",
    "calibration": "calibration TOML",
    "config": "config",
    "bodies": "JSON bodies",
}


def fuzz_all(
    inputs: int, *, seed: int = 0, only: list[str] | None = None, trace_memory: bool = True
) -> list[FuzzResult]:
    """Every target (or those ``only`` names, short names as in SHORT_NAMES) with ``inputs`` each."""
    wanted = None if only is None else {SHORT_NAMES.get(n, n) for n in only}
    scratch = Scratch()
    try:
        targets = make_targets(scratch)
        return [
            fuzz(t, inputs, seed=seed, trace_memory=trace_memory)
            for name, t in targets.items()
            if wanted is None or name in wanted
        ]
    finally:
        scratch.remove()
