"""The measurements CSV as columns (``read_measurement_columns``, what ``snapd locate`` reads): the
same samples as the row reader, or the same error with its line and field, on any file; the
plain files of the benchmarks and data sets never go through the row reader."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from snapd.domain import Sample, SampleColumns
from snapd.errors import InputFileError
from snapd.formats import measurement_columns, read_measurement_columns, read_measurements_csv

# ../shared/data beside the checkout (SNAPD_SHARED_DATA overrides), as benchmarks/shared_data.py.
DATA = Path(os.environ.get("SNAPD_SHARED_DATA") or Path(__file__).resolve().parents[3] / "shared" / "data")

COLUMNS = [
    "tx",
    "rx",
    "rssi",
    "round",
    "seq",
    "t",
    "kind",
    "battery_mv",
    "tx_power",
    "channel",
    "active",
    "note",
]
# Per column: cells it takes (padded, signed, other spellings) and, rarer, cells it refuses.
GOOD = {
    "tx": ["1", "2", " 2 ", "+1", "1_0"],
    "rx": ["3", "4", " 4", "\uff13"],  # a fullwidth 3: int() takes it
    "rssi": ["-50", "-61.25", " -70 ", "1e1", "-0.0"],
    "round": ["", "0", "3", " 12 ", "-2"],
    "seq": ["", "0", "1", " 5 "],
    "t": ["", "1.5", "12", "-0.0", "0", "1e9"],
    "kind": ["", "dbm", "ADC", " Dbm "],
    "battery_mv": ["", "2900", " 3000 "],
    "tx_power": ["", "5", "-3"],
    "channel": ["", "1", "2", " 11 "],
    "active": ["", "1", "3", "4"],
    "note": ["", "x", " any thing "],
}
BAD = ["", " ", "x", "0", "-1", "1.5", "nan", "inf", "mw", "1,2"]


def outcome(path: Path, read: object) -> object:
    try:
        return read(path)  # type: ignore[operator]
    except InputFileError as err:
        return ("error", err.line, err.field, err.problem)


def rows_as_columns(path: Path) -> SampleColumns:
    return SampleColumns.from_samples(read_measurements_csv(path))


@st.composite
def csv_texts(draw: st.DrawFn) -> str:
    header = draw(st.lists(st.sampled_from(COLUMNS), min_size=1, max_size=8))
    if draw(st.integers(0, 4)):
        header = ["tx", "rx", "rssi", *header]
    names = [draw(st.sampled_from([h, h.upper(), f" {h} "])) for h in header]
    rows = []
    for _ in range(draw(st.integers(0, 6))):
        cells = [draw(st.sampled_from(BAD if draw(st.integers(0, 40)) == 0 else GOOD[h])) for h in header]
        cut = draw(st.integers(0, 30))
        if cut == 0:
            cells = cells[:-1]  # a short row
        elif cut == 1:
            cells.append("extra")
        elif cut == 2:
            cells = [" "] * len(cells)  # a blank row
        rows.append(",".join(cells))
    end = draw(st.sampled_from(["\n", "\n", "\r\n", "\n\n", "", "\r"]))
    text = end.join([",".join(names), *rows]) + end
    if draw(st.integers(0, 19)) == 0:
        text = text.replace("2", '"2"', 1)
    return text


@given(csv_texts())
def test_any_file_reads_as_the_row_reader_reads_it(
    tmp_path_factory: pytest.TempPathFactory, text: str
) -> None:
    path = tmp_path_factory.mktemp("m") / "m.csv"
    path.write_bytes(text.encode("utf-8"))
    assert outcome(path, read_measurement_columns) == outcome(path, rows_as_columns)


@pytest.mark.parametrize(
    "text",
    [
        "tx,rx,rssi,seq,round,t,kind,battery_mv,tx_power,active\n5,6,-40\n1,2,-50,,,,,,,7\n",
        "tx,rx,rssi,channel\n1,2,-50,11\n2,1,-51,0\n",
        "tx,rx,rssi\n1,2,-50\n\n2,1,x\n",
        "tx,rx,rssi\n1,1,-50\n",
        "tx,rx,rssi\n",
        "",
    ],
)
def test_bad_files_are_refused_with_the_row_readers_words(tmp_path: Path, text: str) -> None:
    path = tmp_path / "m.csv"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputFileError) as info:
        read_measurement_columns(path)
    with pytest.raises(InputFileError) as rows:
        read_measurements_csv(path)
    assert str(info.value) == str(rows.value)


def test_a_missing_file_and_an_empty_name_likewise(tmp_path: Path) -> None:
    for name in ("", str(tmp_path / "absent.csv"), str(tmp_path)):
        with pytest.raises(InputFileError) as info:
            read_measurement_columns(name)
        with pytest.raises(InputFileError) as rows:
            read_measurements_csv(name)
        assert str(info.value) == str(rows.value)


def plain_files(tmp_path: Path) -> list[Path]:
    from benchmarks.synthetic import make_network, write_network

    write_network(make_network(60, degree=8.0, seed=3), tmp_path / "net")
    found = [tmp_path / "net" / "measurements.csv"]
    found += sorted(DATA.glob("*/measurements.csv"))
    ours = tmp_path / "ours.csv"
    from snapd.formats import write_measurements_csv

    write_measurements_csv(
        ours,
        [
            Sample(1, 2, -50.5, "dbm", 3, 0, 12.5, 2900, 5, 11, 1),
            Sample(2, 1, 300.0, "adc", 3, 0, None, 2950, None, 12, 1),
        ],
    )
    return [*found, ours]


def test_plain_files_do_not_need_the_row_reader(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    files = plain_files(tmp_path)
    expected = [rows_as_columns(p) for p in files]

    def refuse(path: object) -> list[Sample]:
        raise AssertionError(f"{path} went through the row reader")

    monkeypatch.setattr(measurement_columns, "read_measurements_csv", refuse)
    assert [read_measurement_columns(p) for p in files] == expected
