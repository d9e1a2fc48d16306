"""The measurements CSV reader: what it accepts (spaces, short and blank rows, any column order)
and the error, line and field of every bad cell."""

from __future__ import annotations

import gc
from pathlib import Path

import pytest

from snapd.domain import Sample
from snapd.errors import InputFileError
from snapd.formats import read_measurements_csv, write_measurements_csv


def _read(tmp_path: Path, text: str) -> list[Sample]:
    path = tmp_path / "m.csv"
    path.write_text(text, encoding="utf-8")
    return read_measurements_csv(path)


def test_cells_are_stripped_short_rows_padded_blank_rows_skipped(tmp_path: Path) -> None:
    text = (
        " RSSI , kind,tx,rx,seq,round,t,battery_mv,tx_power\n"
        " -61.5 , DBM , 3 , 7 , 4 , 2 , 1.25 , 2900 , 5 \n"
        "\n"
        " , , \n"
        "-70,,7,3\n"
        "-44,adc,1,2,,,,,,extra\n"
    )
    got = _read(tmp_path, text)
    assert got == [
        Sample(3, 7, -61.5, "dbm", 2, 4, 1.25, 2900, 5),
        Sample(7, 3, -70.0, "dbm"),
        Sample(1, 2, -44.0, "adc"),
    ]
    assert gc.isenabled()


@pytest.mark.parametrize(
    ("row", "line", "field", "problem"),
    [
        ("x,2,-50", 3, "tx", "'x' is not a whole number"),
        ("0,2,-50", 3, "tx", "0 is below 1"),
        ("1,-3,-50", 3, "rx", "-3 is below 1"),
        ("1,1,-50", 3, None, "tx and rx are both 1: a sensor cannot measure itself"),
        ("1,2,nan", 3, "rssi", "'nan' is not a finite number"),
        ("1,2,", 3, "rssi", "'' is not a number"),
        ("1,2,-50,1.5", 3, "seq", "'1.5' is not a whole number"),
        ("1,2,-50,,ten", 3, "round", "'ten' is not a whole number"),
        ("1,2,-50,,,inf", 3, "t", "'inf' is not a finite number"),
        ("1,2,-50,,,,mw", 3, "kind", "'mw' is not one of dbm, adc"),
        ("1,2,-50,,,,,3.3v", 3, "battery_mv", "'3.3v' is not a whole number"),
        ("1,2,-50,,,,,,high", 3, "tx_power", "'high' is not a whole number"),
        ("1,2,-50,,,,,,,7", 3, "active", "active is 7: the sweep's sensor must be tx or rx"),
    ],
)
def test_each_bad_cell_names_its_line_and_field(
    tmp_path: Path, row: str, line: int, field: str | None, problem: str
) -> None:
    header = "tx,rx,rssi,seq,round,t,kind,battery_mv,tx_power,active\n"
    with pytest.raises(InputFileError) as info:
        _read(tmp_path, header + "5,6,-40\n" + row + "\n")
    assert (info.value.line, info.value.field, info.value.problem) == (line, field, problem)
    assert gc.isenabled()


def test_no_rows_after_the_header_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match="no measurements after the header"):
        _read(tmp_path, "tx,rx,rssi\n\n , ,\n")


@pytest.mark.parametrize(
    ("cell", "problem"),
    [("0", "0 is not a channel label (labels start at 1)"), ("-2", "-2 is not a channel label (labels start at 1)"),
     ("eleven", "'eleven' is not a whole number")],
)  # fmt: skip
def test_a_bad_channel_names_its_line_and_field(tmp_path: Path, cell: str, problem: str) -> None:
    with pytest.raises(InputFileError) as info:
        _read(tmp_path, f"tx,rx,rssi,channel\n1,2,-50,11\n2,1,-51,{cell}\n")
    assert (info.value.line, info.value.field, info.value.problem) == (3, "channel", problem)


def test_the_channel_column_is_read_and_written_only_when_some_sample_has_one(tmp_path: Path) -> None:
    got = _read(tmp_path, "tx,rx,rssi,channel\n1,2,-50,11\n2,1,-51,\n3,1,-60, 2 \n")
    assert [s.channel for s in got] == [11, None, 2]
    out = tmp_path / "out.csv"
    write_measurements_csv(out, got)
    assert out.read_text().splitlines() == [
        "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power,channel",
        "1,2,-50,,,,dbm,,,11",
        "2,1,-51,,,,dbm,,,",
        "3,1,-60,,,,dbm,,,2",
    ]
    assert read_measurements_csv(out) == got
    write_measurements_csv(out, (Sample(1, 2, -50.0), Sample(2, 1, -51.0)))  # no channel: as before
    assert out.read_text().splitlines()[0] == "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power"


def test_the_active_column_round_trips(tmp_path: Path) -> None:
    samples = [
        Sample(1, 2, -50.0, round=3, seq=0, t=1.5, active=1),
        Sample(2, 1, -51.0, round=3, seq=0, t=1.5),
    ]
    path = tmp_path / "m.csv"
    write_measurements_csv(path, samples)
    assert read_measurements_csv(path) == samples


@pytest.mark.parametrize("name", ["", "  "])
def test_an_empty_file_name_is_named_as_such(name: str) -> None:
    with pytest.raises(InputFileError, match=r"an empty file name"):
        read_measurements_csv(name)
