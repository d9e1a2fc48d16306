"""The ``snapd`` command line: one subcommand per module in ``snapd.cli``.

Every subcommand module has ``configure(parser)`` and ``execute(args) -> int``. Errors meant for
the user (``SnapdError``) become one line on stderr and their exit code; anything else is a bug,
reported in one line too (``--debug`` shows the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from snapd import __version__
from snapd.errors import EXIT_FAILURE, EXIT_USAGE, SnapdError

COMMANDS: dict[str, str] = {
    "run": "the daemon: rounds, storage and the HTTP API (default: the embedded simulated network)",
    "sim": "only the simulated sensor network, behind a pseudo-terminal or a TCP port",
    "locate": "offline localization of recorded measurements -> positions JSON",
    "calibrate": "fit the RSSI-to-distance calibration from measurements with known positions",
    "export": "a stored round as measurements CSV",
    "capture": "record a serial port's raw traffic to JSON lines, or replay a recording",
    "status": "ask a running daemon: its link, sensors, round and positions",
    "nodes": "ask a running daemon: the sensors it knows",
    "positions": "ask a running daemon: its latest positions, once or as they change (--watch)",
    "rounds": "tell a running daemon: start, stop or list rounds",
    "calibration": "ask or tell a running daemon: show, set or reset its calibration",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def _command_module(name: str) -> ModuleType:
    return importlib.import_module(f"snapd.cli.{name}")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``only``, the other subcommands' modules are not imported
    (their options are not needed to run one command, and importing the daemon's costs 0.3 s)."""
    parser = _Parser(prog="snapd", description="Localize a wireless sensor network from RSSI (SNAP daemon).")
    parser.add_argument("--version", action="version", version=f"snapd {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of internal errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name, help_text in COMMANDS.items():
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            _command_module(name).configure(cmd)
    return parser


def _chosen_command(argv: Sequence[str]) -> str | None:
    """The subcommand named on the command line (the global options take no values)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg if arg in COMMANDS else None
    return None


# Commands that run one batch computation: OpenBLAS gets one thread unless the user chose otherwise.
# Their dense products are small, and on a busy 2-core machine OpenBLAS's threads wait for each
# other at every call: `snapd locate` of Patwari's 44 sensors took 5.7-10.5 s under load 7 with
# the default threads, 0.6-0.7 s with one. Set before numpy is first imported (by the command).
ONE_BLAS_THREAD = frozenset({"locate"})


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    command = _chosen_command(args_list)
    if command in ONE_BLAS_THREAD:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    parser = build_parser(command)
    args = parser.parse_args(args_list)
    try:
        result: int = _command_module(args.command).execute(args)
        return result
    except SnapdError as err:
        sys.stderr.write(f"snapd {args.command}: {err}\n")
        return err.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader went away (`snapd sim --list | head`): stop quietly, as other tools do.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_FAILURE
    except Exception as err:
        if args.debug:
            raise
        sys.stderr.write(
            f"snapd {args.command}: internal error: {type(err).__name__}: {err} (rerun with --debug)\n"
        )
        return EXIT_FAILURE


if __name__ == "__main__":
    raise SystemExit(main())
