"""`snapd sim`: only the simulated sensor network, behind a pty or a TCP port, or as files.

snapd sim [SCENARIO] (--pty | --tcp HOST:PORT) [--truth FILE] [--calibration-out FILE] [--seed N]
snapd sim SCENARIO --measurements OUT.csv [--truth FILE] [--channels 26,11,...]   # offline
snapd sim SCENARIO --calibration-session DIR                   # the paper's calibration phase
snapd sim SCENARIO --calibration-out FILE [--truth FILE]      # only those files
snapd sim --list
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
import sys
from pathlib import Path

from snapd.cli.progress import Progress
from snapd.errors import UsageError
from snapd.formats import write_calibration_toml, write_measurements_csv, write_positions_csv
from snapd.sim import (
    EmbeddedSimulator,
    Scenario,
    builtin_scenarios,
    calibration_session,
    field_samples,
    load_scenario,
    round_samples,
    serve_tcp,
)

POLLS = 20  # per link and direction, as a round of the daemon's defaults
# An offline field (3000 sensors) has some 132,000 links: one poll each way is 264,627 rows
# (7.5 MB, 13 s under load 20); twenty polls, the default before, wrote 5.3 million rows.
FIELD_POLLS = 1


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", default="paper-exp1", help="a built-in name or a TOML file")
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--pty", action="store_true", help="serve on a pseudo-terminal (prints its path first)")
    mode.add_argument("--tcp", metavar="HOST:PORT", help="serve on a TCP port, like ser2net")
    mode.add_argument("--measurements", metavar="OUT.csv", help="write one round's measurements, no protocol")
    mode.add_argument("--calibration-session", metavar="DIR", help="write measurements.csv and positions.csv")
    mode.add_argument("--list", action="store_true", help="list the built-in scenarios")
    parser.add_argument("--truth", metavar="FILE", help="write the true positions as positions CSV")
    parser.add_argument(
        "--calibration-out",
        metavar="FILE",
        help="write the scenario's calibration TOML here (for snapd run or locate --calibration);"
        " without --pty or --tcp, only that (and --truth)",
    )
    parser.add_argument("--seed", type=int, help="random seed (default: the scenario's)")
    parser.add_argument(
        "--time-scale", type=float, help="simulated seconds per wall second (default: the scenario's)"
    )
    parser.add_argument("--baud", type=int, help="serial baud rate (default: the scenario's, 57600)")
    parser.add_argument(
        "--polls",
        type=int,
        help="polls per link for --measurements (default 20; 1 for an offline field, whose"
        " 132,000 links give 264,627 rows at one poll)",
    )
    parser.add_argument(
        "--channels",
        metavar="LIST",
        help="with --measurements: one pass per radio channel in turn, e.g. 26,11,16,21 (labels"
        " 1..255; the samples get a channel column); default one channel, none recorded",
    )
    parser.add_argument("--link-dir", metavar="DIR", help="where the stable symlink to the pty goes")
    parser.add_argument("--run-for", type=float, metavar="SECONDS", help="stop after this many wall seconds")


def _channels(text: str | None) -> tuple[int, ...]:
    """``--channels 26,11,16``: distinct labels 1..255, in the order given."""
    if text is None:
        return ()
    out: list[int] = []
    for part in text.split(","):
        item = part.strip()
        if not item.isdigit() or not 1 <= int(item) <= 255:
            raise UsageError(f"--channels: {item!r} is not a channel (1..255)")
        if int(item) in out:
            raise UsageError(f"--channels: channel {item} is given twice")
        out.append(int(item))
    return tuple(out)


def execute(args: argparse.Namespace) -> int:
    if args.list:
        names = builtin_scenarios()
        width = max(len(name) for name in names)
        for name in names:
            sc = load_scenario(name)
            print(f"{name:{width}s} {len(sc.nodes):5d} sensors  {sc.description}")
        return 0
    if args.time_scale is not None and not 0.0 < args.time_scale <= 1e6:
        raise UsageError(f"--time-scale must be in (0, 1e6], not {args.time_scale}")
    if args.polls is not None and args.polls < 1:
        raise UsageError(f"--polls must be at least 1, not {args.polls}")
    channels = _channels(args.channels)
    if channels and not args.measurements:
        raise UsageError("--channels goes with --measurements (a served network takes its rounds' channels)")
    scenario = load_scenario(args.scenario)
    if channels and scenario.offline:
        raise UsageError(f"--channels: {scenario.name} is an offline field, measured on one channel")
    if args.polls is None:
        args.polls = FIELD_POLLS if scenario.offline else POLLS
    if args.truth:
        write_positions_csv(args.truth, scenario.truth_rows())
    if args.calibration_out:
        _write_calibration(args.calibration_out, scenario)
    if args.measurements:
        progress = Progress("snapd sim")  # drawn on a terminal only
        if scenario.offline:
            advance = progress.count(f"{scenario.name}: the links' samples, pass", 2 * args.polls)
            samples = field_samples(
                scenario, polls=args.polls, seed=args.seed, progress=lambda done, _total: advance(done)
            )
            progress.end()
            write_measurements_csv(args.measurements, progress.track(samples, "writing rows", len(samples)))
        else:
            one_round = round_samples(scenario, polls=args.polls, seed=args.seed, channels=channels)
            write_measurements_csv(args.measurements, one_round)
        return 0
    if args.calibration_session:
        out = Path(args.calibration_session)
        out.mkdir(parents=True, exist_ok=True)
        samples, rows = calibration_session(scenario, polls=args.polls, seed=args.seed)
        write_measurements_csv(out / "measurements.csv", samples)
        write_positions_csv(out / "positions.csv", rows)
        print(out / "measurements.csv")
        print(out / "positions.csv")
        return 0
    if not (args.pty or args.tcp):
        if args.truth or args.calibration_out:
            return 0  # only the files asked for: nothing to serve
        raise UsageError(
            "say where to serve: --pty or --tcp HOST:PORT (or --measurements, --calibration-out, --list)"
        )
    return asyncio.run(_serve(args, scenario))


def _write_calibration(path: str, scenario: Scenario) -> None:
    comment = f"the calibration of the simulated scenario {scenario.name} (from {scenario.source})"
    try:
        write_calibration_toml(path, scenario.calibration, comment)
    except OSError as err:
        raise UsageError(f"--calibration-out {path}: cannot write: {err.strerror or err}") from None


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise UsageError(f"--tcp wants HOST:PORT (e.g. 127.0.0.1:2001), not {text!r}")
    return host, int(port)


async def _serve(args: argparse.Namespace, scenario: Scenario) -> int:
    options = {"seed": args.seed, "time_scale": args.time_scale, "baudrate": args.baud}
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    if args.tcp:
        host, port = _host_port(args.tcp)
        tcp = await serve_tcp(scenario, host, port, **options)
        serial = f"socket://{host}:{tcp.port}"
        closer = tcp.close
    else:
        sim = await EmbeddedSimulator.start(scenario, link_dir=args.link_dir, **options)
        serial = sim.device_path
        closer = sim.close
    print(serial, flush=True)  # stdout's first line: where snapd run connects
    # Without the scenario's calibration snapd run uses its default model, and the distances
    # (the map's scale) come out wrong: say which file holds it, and how to pass it.
    calibration = args.calibration_out or scenario.source
    sys.stderr.write(
        f"snapd sim: {scenario.name} ({len(scenario.nodes)} sensors); its calibration: {calibration}\n"
        f"snapd sim: run snapd run --serial {serial} --calibration {calibration}; Ctrl-C stops\n"
    )
    try:
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(args.run_for):
                await stop.wait()
    finally:
        await closer()
    return 0
