"""`snapd locate`: files in, positions JSON out, every bad input a clear error with exit code 2."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from snapd.cli import locate as command
from snapd.errors import EXIT_USAGE, SnapdError
from snapd.estimator.synthetic import random_layout, simulate
from tests.timeouts import scaled


def _run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    command.configure(parser)
    return command.execute(parser.parse_args(argv))


def _write_measurements(path: Path, seed: int = 3, n: int = 9) -> np.ndarray:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 10.0, rng)
    m = simulate(truth, a=-23.0, c=-37.7, sigma_db=2.0, rng=rng, samples=3, sigma_fast_db=1.0)
    lines = ["tx,rx,rssi,kind,seq"]
    for k, (t, r, s) in enumerate(zip(m.node_ids[m.tx], m.node_ids[m.rx], m.rssi, strict=True)):
        lines.append(f"{t},{r},{s:.2f},dbm,{k}")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return truth


CAL_TOML = '[calibration]\nunit = "dbm"\na = -23.0\nb = 1.0\nc = -37.7\nsigma_db = 2.0\n'


def test_locate_writes_the_positions_json(tmp_path: Path) -> None:
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    cal = tmp_path / "cal.toml"
    cal.write_text(CAL_TOML, encoding="utf-8")
    out = tmp_path / "out.json"
    assert _run([str(meas), "--calibration", str(cal), "-o", str(out)]) == 0
    doc = json.loads(out.read_text(encoding="utf-8"))
    assert doc["frame"] == "relative"
    assert [n["id"] for n in doc["nodes"]] == list(range(1, 10))
    assert all(math.isfinite(n["x"]) and math.isfinite(n["y"]) for n in doc["nodes"])


@pytest.mark.parametrize(
    ("start", "solver", "bidirectional"),
    [("trilateration", "gauss-newton", "separate"), ("mds", "ranges", "merge"), ("smacof", "ml", "average")],
)
def test_every_paper_method_is_selectable(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], start: str, solver: str, bidirectional: str
) -> None:
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    argv = [str(meas), "--start", start, "--solver", solver, "--bidirectional", bidirectional]
    assert _run([*argv, "--first-readings", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["info"]["start"] == start
    assert doc["info"]["solver"] == solver
    assert doc["info"]["bidirectional"] == bidirectional


def test_anchors_give_the_absolute_frame(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    meas = tmp_path / "m.csv"
    truth = _write_measurements(meas)
    anchors = tmp_path / "anchors.csv"
    anchors.write_text(
        "id,x,y\n" + "".join(f"{k + 1},{truth[k, 0]},{truth[k, 1]}\n" for k in (0, 4, 8)), encoding="utf-8"
    )
    assert _run([str(meas), "--anchors", str(anchors)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frame"] == "absolute"
    first = doc["nodes"][0]
    assert (first["x"], first["y"]) == pytest.approx((truth[0, 0], truth[0, 1]), abs=0.05)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "empty"),
        ("tx,rx,rssi\n", "no measurements"),
        ("tx,rx,rssi\n1,2,nan\n", "not a finite number"),
        ("tx,rx,rssi\n1,2,inf\n", "not a finite number"),
        ("tx,rx,rssi\n1,1,-50\n", "cannot measure itself"),
        ("tx,rx,rssi,kind\n1,2,300,adc\n", "battery_mv"),
        ("tx,rssi\n1,-50\n", "missing column"),
    ],
)
def test_bad_measurements_are_a_clear_usage_error(tmp_path: Path, content: str, message: str) -> None:
    meas = tmp_path / "bad.csv"
    meas.write_text(content, encoding="utf-8")
    with pytest.raises(SnapdError, match=message) as info:
        _run([str(meas)])
    assert info.value.exit_code == EXIT_USAGE
    assert "bad.csv" in str(info.value)


def test_bad_calibration_and_anchors_are_clear_errors(tmp_path: Path) -> None:
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    cal = tmp_path / "cal.toml"
    cal.write_text("[calibration]\na = 0\n", encoding="utf-8")
    with pytest.raises(SnapdError, match="a = 0"):
        _run([str(meas), "--calibration", str(cal)])
    anchors = tmp_path / "a.csv"
    anchors.write_text("id,x,y\n1,0,0\n2,1,0\n77,0,1\n", encoding="utf-8")
    with pytest.raises(SnapdError, match="sensor 77 has no measurements"):
        _run([str(meas), "--anchors", str(anchors)])
    # Too few, on one line, or at one spot: refused whatever the frame asked for (two anchors
    # used to fall back to the relative frame silently).
    for rows, says in [
        ("1,0,0\n", r"a\.csv: too few anchors: 1 given"),
        ("1,0,0\n2,1,0\n", r"a\.csv: too few anchors: 2 given"),
        ("1,0,0\n2,1,1\n3,2,2\n", "the 3 anchors lie on one line"),
        ("1,0,0\n2,0,0\n3,2,2\n", r"sensors 1 and 2 are both at \(0, 0\)"),
    ]:
        anchors.write_text("id,x,y\n" + rows, encoding="utf-8")
        for frame in (["--frame", "absolute"], []):
            with pytest.raises(SnapdError, match=says) as info:
                _run([str(meas), "--anchors", str(anchors), *frame])
            assert info.value.exit_code == EXIT_USAGE
    cal.write_text('[calibration]\nunit = "dbm"\na = 5\n', encoding="utf-8")
    with pytest.raises(SnapdError, match=r"field 'calibration\.a': must be negative in dbm") as info:
        _run([str(meas), "--calibration", str(cal)])
    assert info.value.exit_code == EXIT_USAGE
    with pytest.raises(SnapdError, match="--anchors"):
        _run([str(meas), "--frame", "absolute"])
    with pytest.raises(SystemExit):  # argparse: "argument --first-readings: must be a whole number ..."
        _run([str(meas), "--first-readings", "0"])


@pytest.mark.parametrize("option", ["--calibration", "--anchors", "--config", "--output"])
def test_an_empty_file_option_is_refused_naming_it(tmp_path: Path, option: str) -> None:
    # `--calibration "$CAL"` with CAL unset: an error, not the default model and a warning.
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    with pytest.raises(SnapdError, match=f"{option}: an empty value") as info:
        _run([str(meas), option, ""])
    assert info.value.exit_code == EXIT_USAGE


def test_input_that_places_nothing_is_one_clear_line_and_exit_1(tmp_path: Path) -> None:
    # One link between two sensors: nothing can be placed. It used to print numpy's
    # "RuntimeWarning: invalid value encountered in subtract" and exit 0 with converged false.
    meas = tmp_path / "one.csv"
    meas.write_text("round,t,tx,rx,seq,rssi\n1,0,1,2,0,-50\n", encoding="utf-8")
    cal = tmp_path / "cal.toml"
    cal.write_text(CAL_TOML, encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "snapd.cli", "locate", str(meas), "--calibration", str(cal)],
        capture_output=True,
        text=True,
        timeout=scaled(120),
        check=False,
        env={**os.environ, "PYTHONWARNINGS": "default"},
    )
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout == ""
    assert proc.stderr.splitlines() == [
        f"snapd locate: {meas}: no sensor could be placed (2 sensors, links: 1; flagged too_few_links):"
        " more sensors or links are needed"
    ]


def test_duplicate_rows_are_counted_not_double_weighted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    text = meas.read_text(encoding="utf-8").splitlines()
    meas.write_text("\n".join([*text, *text[1:4]]) + "\n", encoding="utf-8")
    assert _run([str(meas)]) == 0
    assert json.loads(capsys.readouterr().out)["info"]["duplicates_dropped"] == 3


def test_the_positions_json_has_one_sensor_per_line_and_reads_back_whole(tmp_path: Path) -> None:
    meas = tmp_path / "m.csv"
    _write_measurements(meas)
    (tmp_path / "cal.toml").write_text(CAL_TOML, encoding="utf-8")
    out = tmp_path / "out.json"
    assert _run([str(meas), "--calibration", str(tmp_path / "cal.toml"), "-o", str(out)]) == 0
    text = out.read_text(encoding="utf-8")
    doc = json.loads(text)
    assert command.positions_text(doc) == text
    node_lines = [line for line in text.splitlines() if line.startswith('    {"id": ')]
    assert len(node_lines) == len(doc["nodes"]) == 9
    assert [json.loads(line.rstrip(",")) for line in node_lines] == doc["nodes"]
    assert set(doc) == {
        "frame",
        "stage",
        "round",
        "updated_at",
        "scale_known",
        "reflection_p",
        "calibration",
        "nodes",
        "info",
    }
    assert (doc["calibration"]["source"], doc["calibration"]["name"]) == (
        "handed",
        str(tmp_path / "cal.toml"),
    )
