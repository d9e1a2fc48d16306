"""`snapd export` through the real CLI entry point, on a real database."""

from __future__ import annotations

from pathlib import Path

import pytest

from snapd.cli.main import main
from snapd.domain import RoundState, Sample
from snapd.formats import read_measurements_csv
from snapd.store import Store


def _run(argv: list[str]) -> int:
    """The exit code, whether main returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)


@pytest.fixture
def state_dir(tmp_path: Path) -> Path:
    with Store.open(tmp_path / "state") as store:
        r = store.create_round(polls=2, give_up=0)
        store.update_round(r.id, state=RoundState.RUNNING)
        store.add_samples(
            r.id, 1, [Sample(tx=2, rx=1, rssi=-51.0, seq=0, t=5.0), Sample(1, 2, -52.0, seq=0, t=5.0)]
        )
    return tmp_path / "state"


def test_export_to_a_file(state_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r1.csv"
    assert main(["export", "1", "--state-dir", str(state_dir), "-o", str(out)]) == 0
    assert [(s.tx, s.rx, s.rssi, s.round) for s in read_measurements_csv(out)] == [
        (2, 1, -51.0, 1),
        (1, 2, -52.0, 1),
    ]
    assert "2 samples" in capsys.readouterr().err


def test_export_to_stdout_from_the_environment_state_dir(
    state_dir: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("SNAPD_STORE__STATE_DIR", str(state_dir))
    assert main(["export", "1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "tx,rx,rssi,round,seq,t,kind,battery_mv,tx_power,active"
    assert lines[1:] == ["2,1,-51,1,0,5,dbm,,,1", "1,2,-52,1,0,5,dbm,,,1"]


def test_export_leaves_a_running_round_alone(state_dir: Path, tmp_path: Path) -> None:
    assert main(["export", "1", "--state-dir", str(state_dir), "-o", str(tmp_path / "x.csv")]) == 0
    with Store.open(state_dir, readonly=True) as store:
        assert store.get_round(1).state is RoundState.RUNNING  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("argv", "code", "message"),
    [
        (["export", "7"], 2, "round 7 is not stored in"),
        (["export", "0"], 2, "round numbers start at 1"),
        (["export", "x"], 2, "'x' is not a round number"),
        (["export", "1", "-o", "/nonexistent/dir/r.csv"], 2, "/nonexistent/dir/r.csv: cannot write it"),
    ],
)
def test_export_errors(
    state_dir: Path, argv: list[str], code: int, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert _run([*argv, "--state-dir", str(state_dir)]) == code
    assert message in capsys.readouterr().err


def test_export_of_an_absent_state_dir(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _run(["export", "1", "--state-dir", str(tmp_path / "none")]) == 78
    assert "store.state_dir: " in capsys.readouterr().err
