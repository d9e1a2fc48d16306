"""``locate`` on samples as columns (what ``snapd locate`` reads): the same measurements as
``Measurements.from_samples`` of the same samples (repeats, units, channels), or the same error
for the same first bad sample."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from snapd.domain import Sample, SampleColumns
from snapd.estimator import Calibration, ChannelCalibration, MeasurementError, Measurements, locate
from snapd.estimator.columns import measurements_from_columns

CALIBRATIONS = [
    Calibration(),
    Calibration(unit="adc"),
    Calibration(channels={2: ChannelCalibration(-35.2), 11: ChannelCalibration(-40.0)}),
]


def outcome(make: object, calibration: Calibration) -> object:
    try:
        m: Measurements = make(calibration)  # type: ignore[operator]
    except MeasurementError as err:
        return ("error", str(err))
    channel = None if m.channel is None else m.channel.tolist()
    return (
        m.node_ids.tolist(),
        m.tx.tolist(),
        m.rx.tolist(),
        m.rssi.tobytes(),
        m.unit,
        m.duplicates,
        channel,
    )


samples_st = st.lists(
    st.builds(
        Sample,
        tx=st.sampled_from([1, 2, 3] * 10 + [2**60]),  # beyond 2^53: one at a time
        rx=st.sampled_from([1, 2, 3]),
        rssi=st.sampled_from([-50.0, -61.5, 300.0, 0.0] * 5 + [math.nan, math.inf]),
        kind=st.sampled_from(["dbm", "adc", "DBM", ""] * 3 + ["volts"]),
        round=st.sampled_from([None, 0, 1]),
        seq=st.sampled_from([None, 0, 1]),
        t=st.sampled_from([None, 0.0, -0.0, 1.0, 3.0] * 5 + [math.nan]),
        battery_mv=st.sampled_from([None, 0, 3000, 3000]),
        tx_power=st.none(),
        channel=st.sampled_from([None, 0, 2, 11]),
        active=st.sampled_from([None, 1, 3]),
    ),
    max_size=12,
)


@given(samples_st, st.sampled_from(CALIBRATIONS))
def test_columns_give_what_the_samples_give(samples: Sequence[Sample], calibration: Calibration) -> None:
    columns = SampleColumns.from_samples(samples)
    by_columns = outcome(lambda cal: measurements_from_columns(columns, cal), calibration)
    assert by_columns == outcome(lambda cal: Measurements.from_samples(samples, cal), calibration)


def test_repeats_by_the_one_rule() -> None:
    """sample_key: (round, channel, active or else t, tx, rx, seq); an active of 3 and a t of 3.0
    are one sweep; None is not 0; a sample without seq never repeats."""
    rows = [
        Sample(1, 2, -50.0, round=1, seq=0, active=1),
        Sample(1, 2, -51.0, round=1, seq=0, active=1),  # a repeat
        Sample(1, 2, -52.0, round=1, seq=0, t=1.0),  # t stands for active: the same sweep 1
        Sample(1, 2, -53.0, round=None, seq=0, active=1),  # no round is not round 0 or 1
        Sample(1, 2, -54.0, round=1, seq=0, active=1, channel=2),  # another channel
        Sample(1, 2, -55.0, round=1, seq=None, active=1),
        Sample(1, 2, -56.0, round=1, seq=None, active=1),  # no seq: never a repeat
    ]
    m = measurements_from_columns(SampleColumns.from_samples(rows))
    assert m.duplicates == 2
    assert m.rssi.tolist() == [-50.0, -53.0, -54.0, -55.0, -56.0]


def test_locate_takes_columns(tmp_path: object) -> None:
    rng = np.random.default_rng(5)
    pos = rng.uniform(0, 20, size=(8, 2))
    rows = [
        Sample(i + 1, j + 1, float(-40.0 - 23.0 * np.log10(np.hypot(*(pos[i] - pos[j]))) + rng.normal(0, 2)))
        for i in range(8)
        for j in range(8)
        if i != j
    ]
    cal = Calibration(a=-23.0, c=-40.0)
    by_rows = locate(rows, cal)
    by_columns = locate(SampleColumns.from_samples(rows), cal)
    assert [(n.id, n.x, n.y, n.cov) for n in by_columns.nodes] == [
        (n.id, n.x, n.y, n.cov) for n in by_rows.nodes
    ]


def test_an_adc_reading_without_battery_is_named_as_from_samples_names_it() -> None:
    rows = [Sample(1, 2, -50.0), Sample(2, 1, 300.0, "adc")]
    with pytest.raises(MeasurementError, match=r"^sample 2 \(2->1\): a adc reading needs"):
        measurements_from_columns(SampleColumns.from_samples(rows))
