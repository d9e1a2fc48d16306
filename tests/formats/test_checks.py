"""The one check of a calibration and the one check of anchors, whatever they came from."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from snapd.errors import InputFileError
from snapd.estimator.calibration import Calibration, ChannelCalibration, NodeCalibration
from snapd.formats import (
    anchor_problem,
    calibration_problems,
    parse_calibration_toml,
    read_anchors_csv,
    read_calibration_toml,
)
from snapd.sim import load_scenario
from snapd.sim.scenario import builtin_scenarios


@pytest.mark.parametrize(
    ("cal", "field", "says"),
    [
        (Calibration(unit="dbm", a=5.0), "calibration.a", "must be negative in dbm"),
        (Calibration(unit="adc", a=-5.0, c=300.0), "calibration.a", "must be positive in adc"),
        (Calibration(a=0.0), "calibration.a", "a = 0 means RSSI does not depend on distance"),
        (Calibration(a=-5000.0), "calibration.a", "within +-1000"),
        (Calibration(unit="dbm", a=-1e-300), "calibration.a", "too flat: at least 1 dbm per decade"),
        (
            Calibration(unit="adc", a=1e-300, c=300.0),
            "calibration.a",
            "too flat: at least 6.65 adc per decade",
        ),
        (Calibration(nodes={3: NodeCalibration(a=-0.5)}), "calibration.nodes.3.a", "too flat"),
        (Calibration(channels={999: ChannelCalibration(c=-30.0)}), "calibration.channels.999", "1..255"),
        (Calibration(b=0.0), "calibration.b", "must be positive"),
        (Calibration(b=-1.0), "calibration.b", "must be positive"),
        (Calibration(sigma_db=0.0), "calibration.sigma_db", "must be positive"),
        (Calibration(c=math.nan), "calibration.c", "finite"),
        (Calibration(c=1e9), "calibration.c", "within +-100000"),
        (Calibration(nodes={3: NodeCalibration(a=4.0)}), "calibration.nodes.3.a", "must be negative in dbm"),
        (Calibration(nodes={3: NodeCalibration(b=0.0)}), "calibration.nodes.3.b", "must be positive"),
        (Calibration(nodes={3: NodeCalibration(c=math.inf)}), "calibration.nodes.3.c", "finite"),
        (
            Calibration(nodes={3: NodeCalibration(tx_offset_db=5000.0)}),
            "calibration.nodes.3.tx_offset_db",
            "+-1000",
        ),
        (
            Calibration(nodes={0: NodeCalibration(c=-40.0)}),
            "calibration.nodes",
            "sensor id 0 is outside 1..65534",
        ),
        (Calibration(nodes={70000: NodeCalibration()}), "calibration.nodes", "sensor id 70000"),
    ],
)
def test_what_makes_a_calibration_unusable_names_the_field(cal: Calibration, field: str, says: str) -> None:
    problems = calibration_problems(cal)
    assert problems[0][0] == field
    assert says in problems[0][1]


def test_usable_calibrations_pass() -> None:
    assert calibration_problems(Calibration()) == []
    assert calibration_problems(Calibration(unit="adc", a=40.0, b=0.5, c=300.0, sigma_db=9.0)) == []
    for name in builtin_scenarios():
        assert calibration_problems(load_scenario(name).calibration) == [], name


def test_a_file_is_refused_with_the_same_words(tmp_path: Path) -> None:
    # what PUT accepted and stored before: RSSI rising with distance in dBm
    path = tmp_path / "cal.toml"
    path.write_text('[calibration]\nunit = "dbm"\na = 5.0\n', encoding="utf-8")
    with pytest.raises(InputFileError, match="must be negative in dbm") as info:
        read_calibration_toml(path)
    assert info.value.field == "calibration.a"
    with pytest.raises(InputFileError, match=r"nodes\.2\.b"):
        parse_calibration_toml("[calibration]\n[calibration.nodes.2]\nb = -1\n", "x.toml")


@pytest.mark.parametrize(
    ("anchors", "says"),
    [
        ({1: (0.0, 0.0)}, "too few anchors: 1 given"),
        ({1: (0.0, 0.0), 2: (3.0, 4.0)}, "too few anchors: 2 given"),
        ({1: (0.0, 0.0), 2: (0.0, 0.0), 3: (1.0, 1.0)}, "sensors 1 and 2 are both at (0, 0)"),
        ({1: (0.0, 0.0), 2: (1.0, 1.0), 3: (2.0, 2.0), 4: (-5.0, -5.0)}, "the 4 anchors lie on one line"),
        ({1: (1e5, 0.0), 2: (1e5 + 1.0, 0.0), 3: (1e5 + 2.0, 0.0)}, "lie on one line"),
        ({1: (0.0, 0.0), 2: (math.nan, 0.0), 3: (1.0, 1.0)}, "sensor 2: coordinates must be finite"),
    ],
)
def test_anchors_that_cannot_fix_the_absolute_frame(
    anchors: dict[int, tuple[float, float]], says: str
) -> None:
    problem = anchor_problem(anchors)
    assert problem is not None
    assert says in problem


def test_anchors_that_can(tmp_path: Path) -> None:
    assert anchor_problem({}) is None  # none: the relative frame
    assert anchor_problem({1: (0.0, 0.0), 2: (6.0, 0.0), 3: (0.0, 7.0)}) is None
    assert anchor_problem({1: (0.0, 0.0), 2: (8.0, 0.0), 3: (4.0, 0.01)}) is None  # weak, but a frame
    path = tmp_path / "a.csv"
    path.write_text("id,x,y\n1,0,0\n2,6,0\n", encoding="utf-8")
    with pytest.raises(InputFileError, match=r"a\.csv: too few anchors: 2 given"):
        read_anchors_csv(path)
