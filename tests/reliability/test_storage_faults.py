"""A full disk and a read-only state directory under the real daemon (quick versions).

Regression for the scheduler: a sample that cannot be committed used to kill the round task
silently (the round stayed ``pending`` for ever and the next POST answered 500); now the round
fails ``store_failed``, a new one is refused with 409 until space is back, and nothing stored
before is lost.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from benchmarks.reliability import storage

# As root the suite mounts a real tiny tmpfs; the fallback for other users (RLIMIT_FSIZE, chmod)
# has not been run on a CI machine, so it is not what this test relies on.
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(os.geteuid() != 0, reason="needs root to mount a small tmpfs"),
]


async def test_a_full_disk_fails_the_round_clearly_and_loses_nothing(tmp_path: Path) -> None:
    result = await storage.full_disk(tmp_path, polls=40)
    assert result.problems() == []
    assert result.checks["the cut round failed store_failed"]
    assert result.rounds_complete == 2  # before the disk filled, and after space came back
    assert result.integrity == "ok"


async def test_a_read_only_state_dir_is_refused_at_start_and_the_file_untouched(tmp_path: Path) -> None:
    result = await storage.read_only(tmp_path, polls=5)
    assert result.problems() == []
    assert result.checks["exit 78 naming store.state_dir"]
    assert result.checks["the file unchanged"]
    assert result.rounds_complete == 2
