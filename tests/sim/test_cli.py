"""`snapd sim`: listing, offline files, the pty it serves and its errors."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from snapd.cli.main import main
from snapd.formats import read_measurements_csv, read_positions_csv, read_positions_rows
from tests.timeouts import scaled


def test_list_names_every_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "--list"]) == 0
    out = capsys.readouterr().out
    names = ("paper-exp1", "paper-exp2", "office", "hall", "mobile", "field", "lab-2g4", "mica2-channels")
    for name in names:
        assert name in out
    # One column each: the sensor counts line up, also after the longest name.
    lines = out.splitlines()
    assert len(lines) == len(names)
    assert len({line.index(" sensors") for line in lines}) == 1


def test_measurements_and_truth_of_a_round(tmp_path: Path) -> None:
    out, truth = tmp_path / "m.csv", tmp_path / "t.csv"
    assert main(["sim", "office", "--measurements", str(out), "--truth", str(truth), "--polls", "3"]) == 0
    samples = read_measurements_csv(out)
    positions = read_positions_csv(truth)
    assert set(positions) == set(range(1, 13))
    # Sensor 12 of the office is dead: it neither measures nor is measured.
    assert all(12 not in (s.tx, s.rx) for s in samples)
    assert {s.kind for s in samples} == {"dbm"}
    assert max(s.seq or 0 for s in samples) == 2


def test_a_round_over_channels_as_measurements(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    one, several = tmp_path / "one.csv", tmp_path / "several.csv"
    assert main(["sim", "lab-2g4", "--measurements", str(one), "--polls", "2"]) == 0
    assert (
        main(["sim", "lab-2g4", "--measurements", str(several), "--polls", "2", "--channels", "26,11,16"])
        == 0
    )
    plain = read_measurements_csv(one)
    tuned = read_measurements_csv(several)
    assert {s.channel for s in plain} == {None}
    assert {s.channel for s in tuned} == {26, 11, 16}
    home = [s for s in tuned if s.channel == 26]
    # The home channel draws what the one-channel round draws; another channel draws its own.
    assert [s.rssi for s in home] == [s.rssi for s in plain]
    other = {(s.tx, s.rx, s.seq): s.rssi for s in tuned if s.channel == 11}
    assert [other[(s.tx, s.rx, s.seq)] for s in plain] != [s.rssi for s in plain]
    assert main(["sim", "lab-2g4", "--measurements", str(several), "--channels", "26,0"]) == 2
    assert "'0' is not a channel (1..255)" in capsys.readouterr().err
    assert main(["sim", "lab-2g4", "--measurements", str(several), "--channels", "11,11"]) == 2
    assert "channel 11 is given twice" in capsys.readouterr().err
    assert main(["sim", "lab-2g4", "--pty", "--channels", "11"]) == 2
    assert "--channels goes with --measurements" in capsys.readouterr().err


def test_the_truth_of_moving_sensors_has_times(tmp_path: Path) -> None:
    truth = tmp_path / "t.csv"
    assert main(["sim", "mobile", "--measurements", str(tmp_path / "m.csv"), "--truth", str(truth)]) == 0
    rows = read_positions_rows(truth)
    assert all(r.t is not None for r in rows)
    walker = [r for r in rows if r.id == 5]
    assert len({(r.x, r.y) for r in walker}) > 10


@pytest.mark.slow
def test_the_large_field_as_measurements(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "field.csv"
    assert main(["sim", "field", "--measurements", str(out)]) == 0  # one poll per link by default
    assert capsys.readouterr().err == ""  # no progress drawn: stderr is not a terminal
    samples = read_measurements_csv(out)
    ids = {s.tx for s in samples} | {s.rx for s in samples}
    assert len(ids) > 2500
    # Sparse: each sensor hears only its neighbourhood.
    assert len(samples) == 264_627  # the figure README and docs/simulator.md give
    per_rx = len(samples) / len(ids)
    assert 5 < per_rx < 300


def test_a_calibration_session_feeds_snapd_calibrate(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "mobile", "--calibration-session", str(tmp_path), "--polls", "10"]) == 0
    capsys.readouterr()
    cal = tmp_path / "cal.toml"
    args = ["calibrate", str(tmp_path / "measurements.csv"), "--positions", str(tmp_path / "positions.csv")]
    assert main([*args, "-o", str(cal)]) == 0
    text = cal.read_text(encoding="utf-8")
    assert "[calibration]" in text
    assert len(read_positions_csv(tmp_path / "positions.csv")) == 6


def test_bad_usage_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "atlantis", "--pty"]) == 2
    assert "no such scenario" in capsys.readouterr().err
    assert main(["sim", "paper-exp1"]) == 2
    assert "--pty or --tcp" in capsys.readouterr().err
    assert main(["sim", "paper-exp1", "--tcp", "nonsense"]) == 2
    assert "HOST:PORT" in capsys.readouterr().err
    assert main(["sim", "field", "--pty"]) == 2
    assert "offline only" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nrelay = 'x'\n", encoding="utf-8")
    assert main(["sim", str(bad), "--pty"]) == 2
    assert str(bad) in capsys.readouterr().err


def test_the_pty_path_is_the_first_line_of_stdout(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "snapd.cli", "sim", "paper-exp1", "--pty", "--link-dir", str(tmp_path),
           "--time-scale", "20", "--run-for", "20"]  # fmt: skip
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True) as proc:
        try:
            assert proc.stdout is not None
            first = proc.stdout.readline().strip()
            assert first == str(tmp_path / "snapd-sim-relay")
            assert os.readlink(first).startswith("/dev/pts/")
        finally:
            proc.terminate()
            proc.wait(timeout=scaled(10))
    assert proc.returncode == 0
    assert not os.path.lexists(tmp_path / "snapd-sim-relay")


async def test_tcp_serves_like_ser2net_and_prints_its_url() -> None:
    import asyncio

    from snapd.wire import frames
    from snapd.wire import messages as m

    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "snapd.cli", "sim", "paper-exp1", "--tcp", "127.0.0.1:0",
        "--time-scale", "20", "--run-for", "30",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        url = (await asyncio.wait_for(proc.stdout.readline(), scaled(20))).decode().strip()
        assert url.startswith("socket://127.0.0.1:")
        port = int(url.rsplit(":", 1)[1])
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        packet = m.to_packet(m.SetPassive(0), dest=2, src=0)
        writer.write(frames.encode_frame(frames.HostFrame(seq=3, packet=packet)))
        await writer.drain()
        decoder = frames.FrameDecoder()
        got: list[frames.Frame] = []
        async with asyncio.timeout(scaled(10)):
            while not any(isinstance(f, frames.MoteFrame) for f in got):
                got += decoder.feed(await reader.read(4096))
        assert got[0] == frames.AckFrame(seq=3)
        writer.close()
        await writer.wait_closed()
    finally:
        proc.terminate()
        await proc.wait()
    assert proc.returncode == 0


def _serve_once(args: list[str]) -> tuple[str, str]:
    """`snapd sim ARGS --pty`: stdout's first line and stderr's first two, then stopped."""
    cmd = [sys.executable, "-m", "snapd.cli", "sim", *args, "--pty", "--time-scale", "20", "--run-for", "30"]
    with subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            assert proc.stdout is not None
            assert proc.stderr is not None
            device = proc.stdout.readline().strip()
            said = proc.stderr.readline() + proc.stderr.readline()
        finally:
            proc.terminate()
            proc.wait(timeout=scaled(10))
    return device, said


def test_the_pty_says_which_calibration_is_the_scenarios(tmp_path: Path) -> None:
    from snapd.formats import read_calibration_toml
    from snapd.sim import load_scenario

    office = load_scenario("office")
    device, said = _serve_once(["office", "--link-dir", str(tmp_path)])
    assert device == str(tmp_path / "snapd-sim-relay")
    assert f"its calibration: {office.source}\n" in said
    assert f"snapd run --serial {device} --calibration {office.source}" in said
    assert read_calibration_toml(office.source) == office.calibration  # the file is usable as it is
    # --calibration-out writes the calibration alone, and the hint names that file.
    out = tmp_path / "office-cal.toml"
    device, said = _serve_once(["office", "--calibration-out", str(out)])
    assert f"--calibration {out}" in said
    assert read_calibration_toml(out) == office.calibration
    assert "[radio]" not in out.read_text(encoding="utf-8")


def test_calibration_out_with_measurements_and_a_bad_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from snapd.formats import read_calibration_toml
    from snapd.sim import load_scenario

    out = tmp_path / "cal.toml"
    assert (
        main(["sim", "paper-exp1", "--measurements", str(tmp_path / "m.csv"), "--calibration-out", str(out)])
        == 0
    )
    assert read_calibration_toml(out) == load_scenario("paper-exp1").calibration
    # Without a place to serve, only the files asked for are written.
    alone, truth = tmp_path / "alone.toml", tmp_path / "truth.csv"
    assert main(["sim", "office", "--calibration-out", str(alone), "--truth", str(truth)]) == 0
    assert read_calibration_toml(alone) == load_scenario("office").calibration
    assert set(read_positions_csv(truth)) == set(range(1, 13))
    assert main(["sim", "paper-exp1", "--pty", "--calibration-out", str(tmp_path / "no" / "cal.toml")]) == 2
    assert "--calibration-out" in capsys.readouterr().err
