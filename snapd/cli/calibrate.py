"""`snapd calibrate`: fit eq. 1 from measurements at known positions, or pick an environment profile."""

from __future__ import annotations

import argparse
import sys

from snapd.errors import UsageError
from snapd.estimator import CalibrationError, CalibrationFit, fit_calibration
from snapd.formats import (
    calibration_problems,
    calibration_to_toml,
    list_profiles,
    load_profile,
    read_measurements_csv,
    read_positions_csv,
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("measurements", nargs="?", metavar="MEASUREMENTS.csv", help="RSSI samples")
    parser.add_argument(
        "--positions", metavar="FILE", help="positions CSV: the true position of every sensor"
    )
    parser.add_argument(
        "-o", "--output", metavar="CAL.toml", help="write the calibration here (default: stdout)"
    )
    parser.add_argument(
        "--per-sensor",
        action="store_true",
        help="also fit each sensor's own a and c (readings it measured) and its transmitter's offset",
    )
    parser.add_argument(
        "--unit",
        choices=("dbm", "adc"),
        help="unit of the calibration (default: the samples' kind; ADC -> dBm needs battery_mv)",
    )
    parser.add_argument(
        "--loss",
        choices=("huber", "l2"),
        default="huber",
        help="huber (default: robust to reflected or blocked links) or plain least squares",
    )
    parser.add_argument(
        "--min-links",
        type=int,
        default=4,
        metavar="N",
        help="with --per-sensor: a sensor that measured fewer links keeps the network's slope (default 4)",
    )
    parser.add_argument(
        "--profile",
        metavar="NAME",
        help="write this environment profile instead of fitting (no measurements)",
    )
    parser.add_argument("--list-profiles", action="store_true", help="list the environment profiles and exit")


def _emit(text: str, output: str | None) -> None:
    if output is None:
        sys.stdout.write(text)
        return
    try:
        with open(output, "w", encoding="utf-8") as stream:
            stream.write(text)
    except OSError as err:
        raise UsageError(f"{output}: cannot write: {err.strerror or err}") from None


def _comment(fit: CalibrationFit, args: argparse.Namespace) -> str:
    command = f"snapd calibrate {args.measurements} --positions {args.positions}"
    if args.per_sensor:
        command += " --per-sensor"
    command += f" --loss {args.loss}"
    return f"fitted by: {command}\n{fit.summary()}"


def execute(args: argparse.Namespace) -> int:
    if args.list_profiles:
        for p in list_profiles():
            cal = p.calibration
            sys.stdout.write(
                f"{p.name:20s} n_p {cal.path_loss_exponent:4.2f}  c {cal.c:7.2f}  sigma {cal.sigma_db:5.2f}"
                f"  {p.description}\n"
            )
        return 0
    if args.profile is not None:
        if args.measurements is not None:
            raise UsageError("--profile takes no measurements: it writes a packaged calibration")
        _emit(load_profile(args.profile).text, args.output)
        return 0
    if args.measurements is None or args.positions is None:
        raise UsageError("give MEASUREMENTS.csv and --positions FILE (or --profile NAME, --list-profiles)")
    if args.min_links < 2:
        raise UsageError(f"--min-links must be at least 2, not {args.min_links}")
    samples = read_measurements_csv(args.measurements)
    positions = read_positions_csv(args.positions)
    try:
        fit = fit_calibration(
            samples,
            positions,
            unit=args.unit,
            per_sensor=args.per_sensor,
            robust=args.loss == "huber",
            min_links_per_sensor=args.min_links,
        )
    except CalibrationError as err:
        raise UsageError(f"{args.measurements}: cannot calibrate: {err}") from None
    # The one check every calibration passes (the daemon's --calibration and API included).
    problems = calibration_problems(fit.calibration)
    if problems:
        field, problem = problems[0]
        raise UsageError(f"{args.measurements}: cannot calibrate: the fitted {field} {problem}")
    text = calibration_to_toml(fit.calibration, comment=_comment(fit, args))
    _emit(text, args.output)
    if args.output is not None:
        sys.stdout.write(fit.summary() + "\n")
    return 0
