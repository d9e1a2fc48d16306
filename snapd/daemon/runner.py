"""The daemon's process life: first log line, start, systemd notifications, signals, stop.

SIGTERM and SIGINT stop cleanly (a running round is stopped with SET_PASSIVE, the database is
closed); SIGHUP reloads the configuration file. Under systemd (``Type=notify``) the daemon says
READY=1 once the HTTP API answers, keeps STATUS= current, pings WATCHDOG=1 only while the event
loop and every task it owns are alive (a pulled cable is not a reason to be restarted), and says
STOPPING=1 when it begins to stop.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import signal
from collections.abc import Mapping
from pathlib import Path

from snapd import __version__
from snapd.config import Settings, load_settings
from snapd.daemon import systemd
from snapd.daemon.core import Daemon
from snapd.daemon.inputs import DEFAULT_SIM_URL, serial_url
from snapd.domain import CalibrationOrigin
from snapd.errors import SnapdError
from snapd.logs import LEVELS

log = logging.getLogger("snapd")

STATUS_EVERY_S = 5.0


def first_line(
    settings: Settings,
    *,
    config_path: str | Path | None,
    demo: bool = False,
    calibration: CalibrationOrigin | None = None,
) -> str:
    """What the daemon runs against, said before anything else: the relay and the calibration
    in use (None: not known, because the start failed before the state directory was read)."""
    url = serial_url(settings)
    cal = "" if calibration is None else f", calibration: {calibration}"
    if not settings.serial.url:
        why = "no --config or --serial given" if config_path is None else "serial.url is empty"
        then = "; continuous rounds start at once" if demo else ""
        return (
            f"snapd {__version__}: {why}: running the embedded simulated network {DEFAULT_SIM_URL}{cal}{then}"
        )
    return f"snapd {__version__}: relay on {url}{cal}"


async def run_daemon(
    settings: Settings,
    *,
    config_path: str | Path | None = None,
    overrides: Mapping[str, object] | None = None,
    demo: bool = False,
) -> int:
    """Run until SIGTERM or SIGINT; returns the exit code. Start-up errors raise SnapdError."""
    loop = asyncio.get_running_loop()
    stopping = asyncio.Event()

    def announce(calibration: CalibrationOrigin | None) -> None:
        # Called by the daemon as soon as it knows the calibration in use (a stored one is read
        # from the state directory first), or before the error that stopped it earlier.
        log.info("%s", first_line(settings, config_path=config_path, demo=demo, calibration=calibration))

    daemon = Daemon(settings, demo=demo, announce=announce)

    def reload() -> None:
        systemd.reloading()
        try:
            fresh = load_settings(config_path, overrides=overrides)
            daemon.reload(fresh)
        except SnapdError as err:  # a bad edit keeps the running configuration
            log.error("SIGHUP: configuration not reloaded: %s", err)
        else:
            logging.getLogger("snapd").setLevel(LEVELS[fresh.log.level])
            log.info("SIGHUP: configuration reloaded")
        systemd.ready(daemon.status_line())

    handled = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stopping.set)
    loop.add_signal_handler(signal.SIGHUP, reload)
    try:
        start = loop.create_task(daemon.start(), name="start")
        stop_wait = loop.create_task(stopping.wait(), name="wait for a stop signal")
        await asyncio.wait({start, stop_wait}, return_when=asyncio.FIRST_COMPLETED)
        if not start.done():  # a signal during start-up
            start.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await start
            await daemon.stop()
            return 0
        start.result()  # a start-up error: raised (daemon.start stopped what it had started)
        # What start-up built (modules, the simulator, the estimator's imports) lives as long as
        # the process: keep it out of the cyclic collector's scans, which otherwise cost the
        # HTTP API a good share of its throughput while a round allocates (docs/benchmarks.md).
        gc.freeze()
        systemd.ready(daemon.status_line())
        watchdog = loop.create_task(_watch(daemon), name="watchdog")
        await stop_wait
        log.info("stopping")
        systemd.stopping()
        watchdog.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await watchdog
        await daemon.stop()
        log.info("stopped")
        return 0
    finally:
        for sig in handled:
            loop.remove_signal_handler(sig)


async def _watch(daemon: Daemon) -> None:
    """STATUS= every few seconds; WATCHDOG=1 at half the watchdog period while all is alive."""
    period = systemd.watchdog_period_s()
    every = min(period / 2.0, STATUS_EVERY_S) if period else STATUS_EVERY_S
    while True:
        await asyncio.sleep(every)
        if period is None:
            systemd.status(daemon.status_line())
        elif daemon.alive():
            systemd.watchdog(daemon.status_line())
        else:
            log.error("a task of the daemon has died: no more watchdog pings (systemd will restart it)")
