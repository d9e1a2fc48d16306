"""`snapd locate`: offline localization of recorded measurements -> positions JSON (docs/formats.md)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from typing import Any

from snapd import collector
from snapd.cli import solver_flags
from snapd.cli.progress import Progress
from snapd.config import EstimatorSettings, load_settings
from snapd.domain import CalibrationOrigin, CalibrationSource
from snapd.errors import InputFileError, SnapdError, UsageError
from snapd.estimator import Calibration, LocateOptions, MeasurementError, locate
from snapd.formats import (
    default_model_note,
    from_estimate,
    positions_to_dict,
    read_anchors_csv,
    read_calibration_toml,
    read_measurement_columns,
)
from snapd.logs import numeric_warnings_logged

log = logging.getLogger(__name__)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("measurements", metavar="MEASUREMENTS.csv", help="RSSI samples (tx,rx,rssi,...)")
    parser.add_argument(
        "--calibration", metavar="FILE", help="calibration TOML (default: a=-23, c=-37.7 dBm, sigma 3.9 dB)"
    )
    parser.add_argument(
        "--anchors",
        metavar="FILE",
        help="positions CSV of sensors with known positions (>= 3: absolute frame)",
    )
    parser.add_argument(
        "-o", "--output", metavar="OUT.json", help="write the positions JSON here (default: stdout)"
    )
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="read the [estimator] settings (solver choices, calibration, anchors) from this snapd.toml",
    )
    parser.add_argument("--no-covariance", action="store_true", help="skip covariances and bounds (faster)")
    solver_flags.add_arguments(parser)


def _settings(args: argparse.Namespace) -> EstimatorSettings:
    """The [estimator] settings as the daemon would read them (file, SNAPD_ESTIMATOR__*), with
    this command line's flags on top."""
    given = solver_flags.overrides(args)
    for flag, value in (
        ("--calibration", args.calibration),
        ("--anchors", args.anchors),
        ("--config", args.config),
        ("--output", args.output),
    ):
        if value is not None and not value.strip():
            # `--calibration "$CAL"` with CAL unset must not quietly become the default model.
            raise UsageError(f"{flag}: an empty value; name the file or leave the option out")
    if args.calibration:
        given["estimator.calibration"] = args.calibration
    if args.anchors:
        given["estimator.anchors"] = args.anchors
    return load_settings(args.config, overrides=given).estimator


def _options(settings: EstimatorSettings, args: argparse.Namespace) -> LocateOptions:
    try:
        return settings.locate_options(covariance=not args.no_covariance)
    except MeasurementError as err:
        raise UsageError(str(err)) from None


def positions_text(doc: dict[str, Any]) -> str:
    """The positions JSON, one sensor per line (readable, and written by the C encoder: with
    ``indent`` Python's encoder takes over, 0.4 s at N = 2000)."""
    nodes = doc.get("nodes", [])
    head = {k: v for k, v in doc.items() if k != "nodes"}
    # json.dumps(value, allow_nan=False) with one encoder for all (dumps builds one per call).
    encode = json.JSONEncoder(allow_nan=False).encode
    lines = ["{"]
    for key, value in head.items():
        if key == "info":
            continue
        lines.append(f"  {json.dumps(key)}: {encode(value)},")
    lines.append('  "nodes": [')
    lines.extend(f"    {encode(node)}," for node in nodes)
    if nodes:
        lines[-1] = lines[-1][:-1]
    lines.append("  ]" + ("," if "info" in head else ""))
    if "info" in head:
        lines.append(f'  "info": {encode(head["info"])}')
    lines.append("}")
    return "\n".join(lines) + "\n"


PROGRESS_ABOVE = 1000  # sensors: a smaller network is located in about a second


def execute(args: argparse.Namespace) -> int:
    # One computation, then exit: the cyclic collector's passes find nothing to free here (peak
    # memory at N = 10,000 the same without them, 334-336 MiB against 329-339 MiB) and cost 0.2 s
    # (0.46 s with the imported modules walked at every full pass; 0.19 s with them set aside).
    with collector.paused():
        return _execute(args)


def _execute(args: argparse.Namespace) -> int:
    settings = _settings(args)
    options = _options(settings, args)
    calibration = read_calibration_toml(settings.calibration) if settings.calibration else Calibration()
    # The samples as columns: no Sample object per row (a 10,000-sensor file has 285,000 rows).
    columns = read_measurement_columns(args.measurements)
    anchors = read_anchors_csv(settings.anchors) if settings.anchors else None
    if options.frame == "absolute" and not anchors:
        raise UsageError("--frame absolute needs --anchors (3 or more sensors at known positions)")
    measured = columns.sensors()
    if anchors:
        for node_id in anchors:
            if node_id not in measured:
                raise InputFileError(settings.anchors, f"sensor {node_id} has no measurements", field="id")
    if not settings.calibration:
        hint = "pass --calibration FILE (snapd calibrate fits one; snapd sim SCENARIO --calibration-out FILE writes a scenario's)"
        sys.stderr.write(f"snapd locate: {default_model_note(hint)}\n")
    sensors = len(measured)
    # A large network takes seconds to minutes: say what runs, on a terminal only.
    progress = Progress("snapd locate", enabled=None if sensors > PROGRESS_ABOVE else False)
    try:
        with (
            progress.timed(f"solving {sensors:,} sensors from {len(columns):,} samples"),
            numeric_warnings_logged(log),
        ):
            # The daemon's call (snapd.daemon.worker) on the samples as read, in their order, as
            # columns: the same measurements as their Sample objects give (estimator.columns).
            positions = locate(columns, calibration, anchors=anchors, options=options)
    except MeasurementError as err:
        raise InputFileError(args.measurements, str(err)) from None
    if not any(n.localizable for n in positions.nodes):
        flags = sorted({f for n in positions.nodes for f in n.flags})
        placed_none = len(positions.nodes)
        links = positions.info.get("links", "?")
        raise SnapdError(
            f"{args.measurements}: no sensor could be placed ({placed_none} sensors, links: {links};"
            f" flagged {', '.join(flags) or 'not localizable'}): more sensors or links are needed"
        )
    origin = (
        CalibrationOrigin(CalibrationSource.HANDED, settings.calibration)
        if settings.calibration
        else CalibrationOrigin(CalibrationSource.DEFAULT)
    )
    # The default model's note above says why the scale may be wrong; the JSON says so too.
    served = from_estimate(positions, stage="final", calibration=calibration, origin=origin)
    text = positions_text(positions_to_dict(served))
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        with open(args.output, "w", encoding="utf-8") as stream:
            stream.write(text)
    except OSError as err:
        raise UsageError(f"{args.output}: cannot write: {err.strerror or err}") from None
    return 0
