"""`snapd calibrate` end to end through the CLI: files in, calibration TOML out, errors as exit 2."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from snapd.cli import calibrate
from snapd.domain import Sample
from snapd.errors import SnapdError
from snapd.formats import (
    PositionRow,
    list_profiles,
    load_profile,
    read_calibration_toml,
    write_measurements_csv,
    write_positions_csv,
)


def main(argv: list[str]) -> int:
    """The CLI's contract for this one command (snapd.cli.main converts SnapdError the same way)."""
    parser = argparse.ArgumentParser(prog="snapd calibrate")
    calibrate.configure(parser)
    assert argv[0] == "calibrate"
    try:
        return calibrate.execute(parser.parse_args(argv[1:]))
    except SnapdError as err:
        sys.stderr.write(f"snapd calibrate: {err}\n")
        return err.exit_code


def _write_case(tmp_path: Path, *, a: float = -23.0, c: float = -42.0) -> tuple[Path, Path]:
    rng = np.random.default_rng(11)
    pos = {i + 1: (float(x), float(y)) for i, (x, y) in enumerate(rng.uniform(0, 15, (12, 2)))}
    samples = [
        Sample(i, j, round(a * math.log10(math.dist(pos[i], pos[j])) + c + float(rng.normal(0, 1.5)), 2))
        for i in pos
        for j in pos
        if i != j
    ]
    meas, positions = tmp_path / "m.csv", tmp_path / "p.csv"
    write_measurements_csv(meas, samples)
    write_positions_csv(positions, [PositionRow(i, x, y) for i, (x, y) in pos.items()])
    return meas, positions


def test_calibrate_writes_a_calibration_that_reads_back(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meas, positions = _write_case(tmp_path)
    out = tmp_path / "cal.toml"
    assert main(["calibrate", str(meas), "--positions", str(positions), "-o", str(out)]) == 0
    cal = read_calibration_toml(out)
    assert cal.a == pytest.approx(-23.0, abs=1.5)
    assert cal.c == pytest.approx(-42.0, abs=1.5)
    assert cal.b == 1.0
    assert cal.sigma_db == pytest.approx(1.5, rel=0.2)
    assert not cal.nodes
    text = out.read_text()
    assert text.startswith("# fitted by: snapd calibrate")
    assert "path-loss exponent" in capsys.readouterr().out


def test_calibrate_per_sensor_to_stdout(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    meas, positions = _write_case(tmp_path)
    assert main(["calibrate", str(meas), "--positions", str(positions), "--per-sensor", "--loss", "l2"]) == 0
    text = capsys.readouterr().out
    assert "[calibration.nodes.12]" in text
    assert "tx_offset_db" in text


def test_calibrate_fits_the_channels_of_a_multi_channel_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rng = np.random.default_rng(4)
    pos = {i + 1: (float(x), float(y)) for i, (x, y) in enumerate(rng.uniform(0, 15, (10, 2)))}
    offsets = {1: -2.0, 2: 0.0, 3: 4.0}  # a file may number its channels 1..K
    samples = []
    for i in pos:
        for j in pos:
            if i == j:
                continue
            line = -23.0 * math.log10(math.dist(pos[i], pos[j])) - 42.0 + float(rng.normal(0, 2.0))
            for ch, off in offsets.items():
                rssi = round(line + off + float(rng.normal(0, 1.5)), 2)
                samples.append(Sample(i, j, rssi, round=1, seq=0, t=float(ch), channel=ch))
    meas, positions = tmp_path / "m.csv", tmp_path / "p.csv"
    write_measurements_csv(meas, samples)
    write_positions_csv(positions, [PositionRow(i, x, y) for i, (x, y) in pos.items()])
    out = tmp_path / "cal.toml"
    assert main(["calibrate", str(meas), "--positions", str(positions), "-o", str(out)]) == 0
    cal = read_calibration_toml(out)
    assert sorted(cal.channels) == [1, 2, 3]
    assert cal.channel_offset(3) - cal.channel_offset(1) == pytest.approx(6.0, abs=1.0)
    assert "[calibration.channels.3]" in out.read_text()
    assert "3 channel(s)" in capsys.readouterr().out


def test_calibrate_errors_exit_2_naming_the_problem(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    meas, positions = _write_case(tmp_path)
    assert main(["calibrate", str(meas)]) == 2
    assert "--positions" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "none.csv"), "--positions", str(positions)]) == 2
    assert "none.csv: no such file" in capsys.readouterr().err
    few = tmp_path / "few.csv"
    few.write_text("id,x,y\n1,0,0\n2,1,1\n")
    assert main(["calibrate", str(meas), "--positions", str(few)]) == 2
    err = capsys.readouterr().err
    assert "cannot calibrate" in err
    assert "no known position" in err
    assert main(["calibrate", str(meas), "--positions", str(positions), "--min-links", "1"]) == 2
    assert main(["calibrate", str(meas), "--profile", "office"]) == 2
    assert main(["calibrate", "--profile", "no-such-place"]) == 2
    assert "known: " in capsys.readouterr().err


def test_profiles_list_and_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["calibrate", "--list-profiles"]) == 0
    listing = capsys.readouterr().out
    for name in ("open-field", "office", "hall", "corridor", "patwari-office"):
        assert name in listing
    out = tmp_path / "office.toml"
    assert main(["calibrate", "--profile", "office", "-o", str(out)]) == 0
    assert read_calibration_toml(out) == load_profile("office").calibration


def test_every_profile_is_a_valid_calibration_with_its_source() -> None:
    profiles = list_profiles()
    assert len(profiles) >= 5
    for p in profiles:
        assert p.source, p.name
        assert p.description, p.name
        assert p.text.lstrip().startswith("#"), f"{p.name}: its justification belongs in a comment"
        assert p.calibration.b == 1.0
        assert p.calibration.a < 0
        assert 1.0 <= p.calibration.path_loss_exponent <= 5.0
    assert load_profile("patwari-office").calibration.sigma_db == 3.92


def test_config_environments_links_to_the_packaged_profiles() -> None:
    root = Path(__file__).resolve().parents[2]
    link = root / "config" / "environments"
    assert link.is_symlink()
    assert link.resolve() == (root / "snapd" / "data" / "environments").resolve()
