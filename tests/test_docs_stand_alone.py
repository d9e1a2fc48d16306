"""The repository's prose stands alone: no doc, help text or comment sends a reader to a file
outside it. Tests and benchmarks (and the scripts that run them) may read the shared data sets
(``../shared/data``, ``SNAPD_SHARED_DATA``); nothing else names that folder."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
# Built from parts, so that this file does not match itself.
OUTSIDE_DOCS = re.compile(
    "|".join(re.escape(name + ".md") for name in ("INTERFACE", "ESTIMATION", "PROTOCOL", "STYLE"))
)
SHARED = re.compile(re.escape("../" + "shared") + "|" + re.escape("/work/" + "shared"))
TEXT = {".py", ".md", ".toml", ".js", ".html", ".css", ".service", ".rules", ".txt", ".cfg", ".sh", ""}
ROOTS = ("snapd", "docs", "tests", "benchmarks", "config", "systemd", "scripts", "debian", ".ci")


def _files() -> list[Path]:
    found = [REPO / "README.md", REPO / "Makefile", REPO / "pyproject.toml"]
    for root in ROOTS:
        base = REPO / root
        if base.is_dir():
            found += [
                p
                for p in base.rglob("*")
                if p.is_file() and p.suffix in TEXT and "__pycache__" not in p.parts
            ]
    return [p for p in found if p.exists()]


def test_no_file_names_a_document_outside_the_repository() -> None:
    offenders = []
    for path in _files():
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), start=1):
            if OUTSIDE_DOCS.search(line):
                offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert offenders == []


def test_only_tests_and_benchmarks_name_the_shared_data_folder() -> None:
    offenders = []
    for path in _files():
        if path.relative_to(REPO).parts[0] in ("tests", "benchmarks", ".ci", "Makefile"):
            continue  # the test suite and its runners may point at the data sets
        text = path.read_text(encoding="utf-8", errors="replace")
        for number, line in enumerate(text.splitlines(), start=1):
            if SHARED.search(line):
                offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert offenders == []
