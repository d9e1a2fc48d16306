"""`snapd locate` asks OpenBLAS for one thread unless the user set a number."""

from __future__ import annotations

import os

import pytest

from snapd.cli import main as cli


def test_locate_gets_one_blas_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    with pytest.raises(SystemExit):
        cli.main(["locate", "--help"])
    assert os.environ["OPENBLAS_NUM_THREADS"] == "1"


def test_a_users_thread_count_is_kept_and_other_commands_are_left_alone(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "4")
    with pytest.raises(SystemExit):
        cli.main(["--debug", "locate", "--help"])
    assert os.environ["OPENBLAS_NUM_THREADS"] == "4"
    monkeypatch.delenv("OPENBLAS_NUM_THREADS")
    with pytest.raises(SystemExit):
        cli.main(["export", "--help"])
    assert "OPENBLAS_NUM_THREADS" not in os.environ
