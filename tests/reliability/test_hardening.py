"""The unit's systemd-analyze security score, and a recorded reason for every exposure left."""

from __future__ import annotations

import shutil

import pytest

from benchmarks.reliability import hardening


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_every_remaining_exposure_has_a_reason() -> None:
    result = hardening.analyze()
    assert result is not None
    assert result.score <= 2.0, result  # "OK" or better; docs/reliability.md records the figure
    assert result.exposures
    unexplained = [e.setting for e in result.exposures if not e.why]
    assert unexplained == []
