"""The domain values: round states."""

from __future__ import annotations

from snapd.domain import RoundState, Sample, dedupe, sample_key


def test_final_states() -> None:
    assert {s for s in RoundState if s.final} == {RoundState.COMPLETE, RoundState.STOPPED, RoundState.FAILED}


def test_a_samples_identity_is_its_exchange_and_direction() -> None:
    a_sweep = Sample(1, 2, -50.0, round=4, seq=0, t=10.0, active=1)
    # Delivered twice (a resent report): one sample, whatever its arrival time.
    assert sample_key(a_sweep) == sample_key(Sample(1, 2, -50.0, round=4, seq=0, t=11.0, active=1))
    # The same link and seq in the other sensor's sweep, the other direction, or round: others.
    assert sample_key(a_sweep) != sample_key(Sample(1, 2, -49.0, round=4, seq=0, t=20.0, active=2))
    assert sample_key(a_sweep) != sample_key(Sample(2, 1, -50.0, round=4, seq=0, t=10.0, active=1))
    assert sample_key(a_sweep) != sample_key(Sample(1, 2, -50.0, round=5, seq=0, t=10.0, active=1))


def test_without_the_active_sensor_the_time_tells_the_sweeps_apart() -> None:
    first, second = Sample(1, 2, -50.0, round=4, seq=0, t=10.0), Sample(1, 2, -49.0, round=4, seq=0, t=20.0)
    assert sample_key(first) != sample_key(second)
    assert sample_key(first) == sample_key(Sample(1, 2, -50.0, round=4, seq=0, t=10.0))


def test_dedupe_keeps_the_first_and_counts_the_rest() -> None:
    s = Sample(1, 2, -50.0, round=1, seq=3, active=1)
    no_seq = Sample(1, 2, -50.0)
    assert sample_key(no_seq) is None
    assert dedupe([s, no_seq, s, no_seq, s]) == ([s, no_seq, no_seq], 2)
