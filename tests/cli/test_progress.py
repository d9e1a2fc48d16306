"""Progress on stderr: drawn on a terminal only, for the long commands (`snapd sim field
--measurements`, `snapd locate` above 1000 sensors)."""

from __future__ import annotations

import io
import os
import pty
import select
import subprocess
import sys
import time
from pathlib import Path

import pytest

from snapd.cli.progress import Progress
from tests.e2e.proc import REPO
from tests.timeouts import scaled


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_counted_stage_redraws_one_line_and_ends_it() -> None:
    out = io.StringIO()
    clock = FakeClock()
    progress = Progress("snapd sim", out, enabled=True, clock=clock)
    rows = []
    for row in progress.track(range(2000), "writing rows", 2000):
        rows.append(row)
        clock.now += 0.001  # 2 s in all: about ten redraws, not two thousand
    assert rows == list(range(2000))
    text = out.getvalue()
    assert text.endswith("\rsnapd sim: writing rows 2,000 / 2,000 (100 %)\n")
    assert text.startswith("\rsnapd sim: writing rows 0 / 2,000 (0 %)")
    assert 5 <= text.count("\r") <= 20
    assert text.count("\n") == 1


def test_a_timed_stage_says_how_long_it_took() -> None:
    out = io.StringIO()
    clock = FakeClock()
    progress = Progress("snapd locate", out, enabled=True, clock=clock)
    with progress.timed("solving 3,000 sensors"):
        clock.now += 12.4
    assert out.getvalue().endswith("\rsnapd locate: solving 3,000 sensors ... 12 s\n")


def test_nothing_is_drawn_into_a_file_or_a_pipe() -> None:
    out = io.StringIO()  # not a terminal
    progress = Progress("snapd sim", out)
    assert not progress.enabled
    assert list(progress.track([1, 2, 3], "writing rows", 3)) == [1, 2, 3]
    with progress.timed("solving"):
        pass
    assert out.getvalue() == ""


def _on_a_terminal(args: list[str], timeout_s: float = scaled(400.0)) -> tuple[int, str]:
    """Runs `python -m snapd.cli ARGS` with stderr on a pseudo-terminal; its exit code and what
    the terminal showed."""
    leader, follower = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "snapd.cli", *args],
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=follower,
        env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
    )
    os.close(follower)
    seen = b""
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([leader], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(leader, 65536)
                except OSError:
                    break  # the child closed the terminal
                if not chunk:
                    break
                seen += chunk
            elif proc.poll() is not None:
                break
        code = proc.wait(timeout=scaled(60))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        os.close(leader)
    return code, seen.decode(errors="replace")


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_the_field_shows_progress_on_a_terminal(tmp_path: Path) -> None:
    field = tmp_path / "field.csv"
    code, shown = _on_a_terminal(["sim", "field", "--measurements", str(field)])
    assert code == 0, shown
    assert "snapd sim: field: the links' samples, pass 2 / 2 (100 %)" in shown
    assert "snapd sim: writing rows 264,627 / 264,627 (100 %)" in shown


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_locate_shows_progress_above_its_threshold(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from snapd.cli import locate as command
    from snapd.cli.main import main

    measurements = tmp_path / "m.csv"
    assert main(["sim", "paper-exp1", "--measurements", str(measurements)]) == 0
    capsys.readouterr()
    calibration = ["--calibration", str(REPO / "snapd" / "data" / "scenarios" / "paper-exp1.toml")]
    args = ["locate", str(measurements), *calibration, "-o", str(tmp_path / "p.json")]
    terminal = Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    assert main(args) == 0
    assert terminal.getvalue() == ""  # 5 sensors: at most PROGRESS_ABOVE, so no progress
    monkeypatch.setattr(command, "PROGRESS_ABOVE", 4)
    assert main(args) == 0
    shown = terminal.getvalue()
    assert shown.startswith("\rsnapd locate: solving 5 sensors from ")
    assert shown.endswith(" s\n")
    assert shown.count("\n") == 1
