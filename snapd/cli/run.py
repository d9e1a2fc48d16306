"""`snapd run`: the daemon (rounds, storage, the HTTP API), by default on the simulated network.

Options override the configuration file, which ``SNAPD_SECTION__KEY`` variables override in turn
(``snapd.config``). With neither ``--config`` nor ``--serial`` (nor a configured ``serial.url``)
the daemon runs the embedded simulated network ``sim://paper-exp1`` with that scenario's
calibration, says so in its first log line, and starts continuous rounds at once (a demo that
shows positions within seconds; stop them with ``POST /api/v1/rounds/{id}/stop``).
"""

from __future__ import annotations

import argparse
import asyncio

from snapd.cli import solver_flags
from snapd.config import load_settings
from snapd.daemon import DEFAULT_SIM_URL, run_daemon
from snapd.logs import setup_logging


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="a TOML configuration (see config/snapd.toml)")
    parser.add_argument(
        "--serial",
        metavar="URL",
        help=f"the relay's serial port: a device, socket://HOST:PORT, serial@PORT:BAUD or sim://SCENARIO"
        f" (default: {DEFAULT_SIM_URL})",
    )
    parser.add_argument(
        "--listen", metavar="HOST:PORT", help="the HTTP API's address (default 127.0.0.1:8080)"
    )
    parser.add_argument("--state-dir", metavar="DIR", help="where the SQLite database lives")
    parser.add_argument("--calibration", metavar="FILE", help="a calibration TOML to use")
    parser.add_argument("--anchors", metavar="FILE", help="a positions CSV of anchor sensors")
    solver_flags.add_arguments(parser)


def overrides(args: argparse.Namespace) -> dict[str, object]:
    """The command line as dotted settings (only the options given)."""
    mapping = {
        "serial": "serial.url",
        "listen": "http.listen",
        "state_dir": "store.state_dir",
        "calibration": "estimator.calibration",
        "anchors": "estimator.anchors",
    }
    given = {
        dotted: getattr(args, name) for name, dotted in mapping.items() if getattr(args, name) is not None
    }
    return given | solver_flags.overrides(args)


def execute(args: argparse.Namespace) -> int:
    cli = overrides(args)
    settings = load_settings(args.config, overrides=cli)
    setup_logging(settings.log.level, settings.log.format)
    demo = args.config is None and not settings.serial.url
    return asyncio.run(run_daemon(settings, config_path=args.config, overrides=cli, demo=demo))
