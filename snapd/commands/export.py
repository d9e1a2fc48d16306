"""`snapd export` (not built yet: see the issue tracker)."""

from __future__ import annotations

import argparse

from snapd.errors import SnapdError


def configure(parser: argparse.ArgumentParser) -> None:
    del parser


def execute(args: argparse.Namespace) -> int:
    del args
    raise SnapdError("'snapd export' is not built yet")
