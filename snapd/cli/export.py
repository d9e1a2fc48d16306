"""`snapd export ROUND [--state-dir DIR] [-o FILE.csv]`: a stored round as measurements CSV.

Opens the database read-only, so it is safe while the daemon runs (and never marks the daemon's
running round as interrupted). The state directory defaults to the daemon's (``store.state_dir``
from ``--config`` and ``SNAPD_...`` variables, else ``$STATE_DIRECTORY``, else
``$XDG_STATE_HOME/snapd``).
"""

from __future__ import annotations

import argparse
import sys

from snapd.config import load_settings, resolve_state_dir
from snapd.errors import UsageError
from snapd.store import Store


def _round_number(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a round number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"round numbers start at 1, not {value}")
    return value


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("round", type=_round_number, metavar="ROUND", help="the round's number")
    parser.add_argument("--state-dir", metavar="DIR", help="the daemon's state directory")
    parser.add_argument("--config", metavar="FILE", help="read store.state_dir from this snapd.toml")
    parser.add_argument("-o", "--output", metavar="FILE.csv", help="write here instead of stdout")


def execute(args: argparse.Namespace) -> int:
    overrides = {"store.state_dir": args.state_dir} if args.state_dir else {}
    settings = load_settings(args.config, overrides=overrides)
    state_dir = resolve_state_dir(settings)
    with Store.open(state_dir, readonly=True, busy_timeout_s=settings.store.busy_timeout_s) as store:
        if store.get_round(args.round) is None:
            raise UsageError(f"round {args.round} is not stored in {store.path}")
        try:
            count = store.export_csv(args.round, args.output if args.output else sys.stdout)
        except OSError as err:
            raise UsageError(f"{args.output}: cannot write it ({err.strerror or err})") from None
    if args.output:
        sys.stderr.write(f"snapd export: round {args.round}: {count} samples -> {args.output}\n")
    return 0
