"""Fault injection against the real daemon process and the simulator (the quick budget of
``python -m benchmarks.reliability``): every sample the daemon received is stored, nothing stored
was never sent, the file is intact, and the daemon recovers.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from benchmarks.reliability import faults

pytestmark = pytest.mark.slow


async def test_the_relay_unplugged_and_plugged_back_during_rounds(tmp_path: Path) -> None:
    result = await faults.unplug(tmp_path, count=3, polls=5)
    assert result.problems() == [], result
    assert result.rounds_complete == 3, result
    assert len(result.recover_s) == 3, result
    assert result.received == result.stored > 0, result


async def test_sigkill_mid_round_then_restart_keeps_every_stored_sample(tmp_path: Path) -> None:
    result = await faults.sigkill(tmp_path, count=3, polls=40)
    assert result.problems() == [], result
    assert result.checks["every sample shown stored before a kill is kept"], result
    assert result.rounds_failed == 3, result  # each cut round: failed, reason "restarted"
    assert result.rounds_complete == 1, result  # the clean round after the last restart
    assert result.notes == ["3x"], result  # no cut round in another state


async def test_line_noise_on_one_percent_of_bytes_stores_no_corrupted_sample(tmp_path: Path) -> None:
    result = await faults.noise(tmp_path, byte_noise=0.01, rounds=1, polls=5)
    assert result.problems() == [], result
    assert result.foreign == 0, result
    assert 0 < result.stored <= result.sent, result
