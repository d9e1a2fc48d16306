"""The calibration TOML's per-channel entries (``[calibration.channels.N] c = ...``): read, written,
checked, and kept through every codec (TOML, the API's JSON, the store's JSON)."""

from __future__ import annotations

import json
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from snapd.errors import InputFileError
from snapd.estimator import Calibration, ChannelCalibration, NodeCalibration
from snapd.formats import (
    calibration_from_dict,
    calibration_problems,
    calibration_to_dict,
    calibration_to_toml,
    parse_calibration_toml,
)
from snapd.store.codec import calibration_from_json, calibration_to_json


def test_a_file_with_channels_reads() -> None:
    cal = parse_calibration_toml(
        "[calibration]\nc = -40.0\n\n[calibration.channels.11]\nc = -38.5\n\n[calibration.channels.26]\nc = -43\n",
        "cal.toml",
    )
    assert cal.channels == {11: ChannelCalibration(c=-38.5), 26: ChannelCalibration(c=-43.0)}
    assert cal.channel_offset(11) == 1.5
    assert cal.channel_offset(26) == -3.0
    assert cal.channel_offset(12) == 0.0


@pytest.mark.parametrize(
    ("table", "field", "says"),
    [
        ("[calibration.channels.0]\nc = -40.0", "calibration.channels.0", "labels start at 1"),
        ("[calibration.channels.x]\nc = -40.0", "calibration.channels.x", "'x' is not a channel label"),
        ('[calibration.channels."-3"]\nc = -40.0', "calibration.channels.-3", "not a channel label"),
        ('[calibration.channels.3]\nc = "loud"', "calibration.channels.3.c", "must be a number, not 'loud'"),
        ("[calibration.channels.3]\nc = true", "calibration.channels.3.c", "must be a number"),
        ("[calibration.channels.3]\nc = nan", "calibration.channels.3.c", "must be finite, not nan"),
        ("[calibration.channels.3]\nc = -inf", "calibration.channels.3.c", "must be finite"),
        ("[calibration.channels.3]\nc = 1e9", "calibration.channels.3.c", "within +-100000"),
        ("[calibration.channels.3]\nd = 1.0", "calibration.channels.3", "unknown key(s) d"),
        ("[calibration.channels.3]\n", "calibration.channels.3.c", "needs c"),
        ("[calibration.channels]\n3 = -40.0", "calibration.channels.3", "must be a table with c"),
        (
            "[calibration.channels.1]\nc = 1.0\n[calibration.channels.01]\nc = 2.0",
            "calibration.channels.1",
            "twice",
        ),
    ],
)
def test_a_bad_channel_entry_is_refused_naming_its_key(table: str, field: str, says: str) -> None:
    with pytest.raises(InputFileError) as info:
        parse_calibration_toml(f"[calibration]\n{table}\n", "cal.toml")
    assert info.value.field == field
    assert says in str(info.value)
    assert "cal.toml" in str(info.value)


def test_channels_that_are_not_a_table_are_refused() -> None:
    with pytest.raises(InputFileError) as info:
        parse_calibration_toml("[calibration]\nchannels = 3\n", "cal.toml")
    assert info.value.field == "calibration.channels"
    with pytest.raises(InputFileError) as info:
        calibration_from_dict({"channels": {"5": {"c": math.nan}}}, "body")
    assert info.value.field == "calibration.channels.5.c"


def test_the_one_check_names_a_bad_channel() -> None:
    assert calibration_problems(Calibration(channels={0: ChannelCalibration(c=-40.0)})) == [
        ("calibration.channels.0", "0 is not a channel label (labels are 1..255)")
    ]
    [(field, problem)] = calibration_problems(Calibration(channels={4: ChannelCalibration(c=math.inf)}))
    assert field == "calibration.channels.4.c"
    assert "finite" in problem


_level = st.floats(min_value=-1e5, max_value=1e5, allow_nan=False, allow_infinity=False)
calibrations = st.builds(
    Calibration,
    unit=st.just("dbm"),
    a=st.floats(min_value=-1000.0, max_value=-1.0, allow_nan=False),
    b=st.floats(min_value=1e-6, max_value=1e6, allow_nan=False),
    c=_level,
    sigma_db=st.floats(min_value=1e-3, max_value=1000.0, allow_nan=False),
    nodes=st.dictionaries(
        st.integers(1, 65534), st.builds(NodeCalibration, c=_level, tx_offset_db=st.just(0.0)), max_size=3
    ),
    channels=st.dictionaries(st.integers(1, 255), st.builds(ChannelCalibration, c=_level), max_size=6),
)


@given(calibrations)
def test_channels_survive_the_toml_the_json_and_the_store(cal: Calibration) -> None:
    assert parse_calibration_toml(calibration_to_toml(cal, comment="fitted"), "cal.toml") == cal
    assert calibration_from_dict(json.loads(json.dumps(calibration_to_dict(cal))), "body") == cal
    assert calibration_from_json(calibration_to_json(cal), "store") == cal
