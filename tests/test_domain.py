"""The domain values: round states."""

from __future__ import annotations

from snapd.domain import RoundState


def test_final_states() -> None:
    assert {s for s in RoundState if s.final} == {RoundState.COMPLETE, RoundState.STOPPED, RoundState.FAILED}
