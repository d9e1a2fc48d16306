"""Prometheus' own checker, ``promtool`` (Debian's prometheus package; ``make test`` installs it
as root, through scripts/install-promtool)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.timeouts import scaled

PROMTOOL = shutil.which("promtool")


def require_promtool() -> str:
    """The promtool path; skips the test without it, unless we are root (then make test should
    have installed it, and its absence is a failure, not a skip)."""
    if PROMTOOL is not None:
        return PROMTOOL
    if os.geteuid() != 0:
        pytest.skip("promtool not installed (Debian's prometheus package; make test installs it as root)")
    pytest.fail("promtool not installed although we are root: run scripts/install-promtool (make test does)")


def check_metrics(scrape: bytes) -> subprocess.CompletedProcess[str]:
    """``promtool check metrics`` on one scrape (text format 0.0.4, on its standard input)."""
    return subprocess.run(
        [require_promtool(), "check", "metrics"],
        input=scrape.decode(),
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )


def check_rules(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [require_promtool(), "check", "rules", str(path)],
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )
