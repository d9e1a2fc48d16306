"""Every parser snapd exposes, fuzzed with 10^4 generated and mutated inputs each (seeded): only
the documented user-facing error escapes, no input hangs, memory stays bounded."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest

from benchmarks.reliability import fuzz
from snapd.http.bodies import BodyLimit
from snapd.wire.frames import FrameDecoder

MEMORY_SLACK = 2 << 20


@pytest.fixture(scope="module")
def targets() -> Iterator[dict[str, fuzz.Target]]:
    scratch = fuzz.Scratch()
    try:
        yield fuzz.make_targets(scratch)
    finally:
        scratch.remove()


@pytest.mark.parametrize("name", ["frames", "measurements CSV", "calibration TOML", "config", "JSON bodies"])
def test_no_exception_escapes_no_hang_memory_bounded(targets: dict[str, fuzz.Target], name: str) -> None:
    result = fuzz.fuzz(targets[name], 10_000, seed=1)
    assert result.problems(MEMORY_SLACK) == []
    assert result.inputs == 10_000


def test_the_seeds_are_valid_inputs(targets: dict[str, fuzz.Target]) -> None:
    # A fuzzer whose seeds are all rejected would only ever test the first check of a parser.
    for name in ("measurements CSV", "calibration TOML", "config", "JSON bodies"):
        target = targets[name]
        accepted = 0
        for seed in target.seeds:
            try:
                target.run(seed)
                accepted += 1
            except target.allowed:
                pass
        assert accepted >= 1, name
    assert len(FrameDecoder().feed(targets["frames"].seeds[0])) == 5
    # and the deep and wide bodies are refused by the limits, not by a crash
    bodies = targets["JSON bodies"]
    for seed in [*bodies.seeds[4:], *bodies.once]:
        with pytest.raises(BodyLimit):
            bodies.run(seed)


def test_an_escaping_exception_is_counted() -> None:
    def broken(data: bytes) -> object:
        if data.startswith(b"x"):
            raise KeyError("boom")
        raise ValueError("documented")

    target = fuzz.Target("broken", broken, (ValueError,), [b"x", b"y"])
    result = fuzz.fuzz(target, 200, seed=3)
    assert result.escapes >= 1
    assert "KeyError" in result.first_escape
    assert result.problems(MEMORY_SLACK)


def test_a_spinning_or_blocked_input_is_counted_as_a_hang(monkeypatch: pytest.MonkeyPatch) -> None:
    # One input spins (the CPU timer stops it), one blocks without using the CPU (the wall-time
    # backstop does); the others return at once.
    monkeypatch.setattr(fuzz, "WALL_FACTOR", 2.0)

    def stuck(data: bytes) -> object:
        if data == b"spin":
            while True:
                pass
        if data == b"block":
            threading.Event().wait()
        return None

    target = fuzz.Target("stuck", stuck, (), [b"spin", b"block", b"fine"])
    result = fuzz.fuzz(target, 3, seed=1, hang_s=0.2, trace_memory=False)
    assert result.hangs == 2
    assert result.problems(MEMORY_SLACK) == ["2 inputs hung"]
