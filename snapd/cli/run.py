"""`snapd run`: the daemon (rounds, storage, the HTTP API), by default on the simulated network.

Options override the configuration file, which ``SNAPD_SECTION__KEY`` variables override in turn
(``snapd.config``). With neither ``--config`` nor ``--serial`` (nor a configured ``serial.url``)
the daemon runs the embedded simulated network ``sim://paper-exp1`` with that scenario's
calibration, says so in its first log line, and starts continuous rounds at once (a demo that
shows positions within seconds; stop them with ``POST /api/v1/rounds/{id}/stop``). When neither
``--serial`` nor the configuration names a port, TinyOS's ``MOTECOM`` variable does, as for
TinyOS's own tools (``serial@/dev/ttyUSB0:mica2``, ``network@HOST:PORT``, ``sf@HOST:PORT``).
"""

from __future__ import annotations

import argparse
import asyncio
import os

from snapd.cli import solver_flags
from snapd.config import Settings, load_settings
from snapd.daemon import DEFAULT_SIM_URL, run_daemon
from snapd.errors import ConfigError
from snapd.logs import setup_logging
from snapd.wire import parse_serial_url


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", metavar="FILE", help="a TOML configuration (see config/snapd.toml)")
    parser.add_argument(
        "--serial",
        metavar="URL",
        help="the relay's serial port: a device, socket://HOST:PORT, serial@PORT:BAUD,"
        f" network@HOST:PORT, sf@HOST:PORT (a TinyOS SerialForwarder) or sim://SCENARIO (default:"
        f" $MOTECOM, else {DEFAULT_SIM_URL})",
    )
    parser.add_argument(
        "--sf-listen",
        metavar="HOST:PORT",
        help="also serve the relay's packets to TinyOS SerialForwarder clients on this loopback"
        " address (e.g. 127.0.0.1:9002: MOTECOM=sf@127.0.0.1:9002 for TinyOS's tools)",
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
        "sf_listen": "serial.sf_listen",
        "listen": "http.listen",
        "state_dir": "store.state_dir",
        "calibration": "estimator.calibration",
        "anchors": "estimator.anchors",
    }
    given = {
        dotted: getattr(args, name) for name, dotted in mapping.items() if getattr(args, name) is not None
    }
    for name, value in [("config", args.config), *((n, getattr(args, n)) for n in mapping)]:
        if isinstance(value, str) and not value.strip():
            # `--serial "$PTY"` with PTY unset must not quietly become the demo network.
            flag = "--" + name.replace("_", "-")
            raise ConfigError(f"{flag}: an empty value; name it or leave the option out")
    return given | solver_flags.overrides(args)


def with_motecom(
    settings: Settings, cli: dict[str, object], config: str | None, env: dict[str, str] | None = None
) -> tuple[Settings, dict[str, object]]:
    """The settings and command line with ``$MOTECOM`` as the port when nothing else names one
    (a bad MOTECOM is a ConfigError naming it); unchanged otherwise."""
    motecom = (os.environ if env is None else env).get("MOTECOM", "").strip()
    if settings.serial.url or not motecom:
        return settings, cli
    if not motecom.startswith("sim://"):
        try:
            parse_serial_url(motecom)
        except ConfigError as err:
            raise ConfigError(f"MOTECOM: {err}") from None
    cli = {**cli, "serial.url": motecom}
    return load_settings(config, overrides=cli), cli


def execute(args: argparse.Namespace) -> int:
    cli = overrides(args)
    settings, cli = with_motecom(load_settings(args.config, overrides=cli), cli, args.config)
    setup_logging(settings.log.level, settings.log.format)
    demo = args.config is None and not settings.serial.url
    return asyncio.run(run_daemon(settings, config_path=args.config, overrides=cli, demo=demo))
