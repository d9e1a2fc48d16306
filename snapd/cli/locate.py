"""`snapd locate`: offline localization of recorded measurements -> positions JSON (INTERFACE.md)."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from snapd.errors import InputFileError, UsageError
from snapd.estimator.api import (
    BIDIRECTIONAL_CHOICES,
    FRAME_CHOICES,
    OFFSET_CHOICES,
    SOLVER_CHOICES,
    START_CHOICES,
    LocateOptions,
    locate,
)
from snapd.estimator.calibration import Calibration
from snapd.estimator.model import MeasurementError, Measurements
from snapd.formats import read_calibration_toml, read_measurements_csv, read_positions_csv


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
        "--start",
        choices=START_CHOICES,
        default="auto",
        help="initial layout: auto (MDS-MAP and SMACOF, best likelihood), the paper's trilateration, "
        "mds, mds-map, smacof, multi (all of them)",
    )
    parser.add_argument(
        "--solver",
        choices=SOLVER_CHOICES,
        default="ml",
        help="ml (maximum likelihood on RSSI, robust, per-node offsets; default), ranges (std "
        "proportional to distance), gauss-newton (the paper's eq. 10, equal weights)",
    )
    parser.add_argument(
        "--bidirectional",
        choices=BIDIRECTIONAL_CHOICES,
        default="average",
        help="readings A->B and B->A: average (default), merge, separate (the paper's three modes)",
    )
    parser.add_argument(
        "--frame",
        choices=FRAME_CHOICES,
        default="auto",
        help="relative (sensor 1 at the origin, 2 on +x, 3 above), absolute (needs >= 3 anchors), "
        "auto (absolute when there are >= 3 anchors)",
    )
    parser.add_argument(
        "--offsets",
        choices=OFFSET_CHOICES,
        default="auto",
        help="estimate per-sensor transmit/receive offsets",
    )
    parser.add_argument(
        "--first-readings",
        type=int,
        metavar="K",
        help="start from the mean of only the first K readings of each link (the paper: 5)",
    )
    parser.add_argument("--no-covariance", action="store_true", help="skip covariances and bounds (faster)")


def _options(args: argparse.Namespace) -> LocateOptions:
    try:
        return LocateOptions(
            start=args.start,
            solver=args.solver,
            bidirectional=args.bidirectional,
            frame=args.frame,
            offsets=args.offsets,
            first_readings=args.first_readings,
            covariance=not args.no_covariance,
        )
    except MeasurementError as err:
        raise UsageError(str(err)) from None


def positions_text(doc: dict[str, Any]) -> str:
    """The positions JSON, one sensor per line (readable, and written by the C encoder: with
    ``indent`` Python's encoder takes over, 0.4 s at N = 2000)."""
    nodes = doc.get("nodes", [])
    head = {k: v for k, v in doc.items() if k != "nodes"}
    lines = ["{"]
    for key, value in head.items():
        if key == "info":
            continue
        lines.append(f"  {json.dumps(key)}: {json.dumps(value, allow_nan=False)},")
    lines.append('  "nodes": [')
    lines.extend(f"    {json.dumps(node, allow_nan=False)}," for node in nodes)
    if nodes:
        lines[-1] = lines[-1][:-1]
    lines.append("  ]" + ("," if "info" in head else ""))
    if "info" in head:
        lines.append(f'  "info": {json.dumps(head["info"], allow_nan=False)}')
    lines.append("}")
    return "\n".join(lines) + "\n"


def execute(args: argparse.Namespace) -> int:
    options = _options(args)
    calibration = read_calibration_toml(args.calibration) if args.calibration else Calibration()
    samples = read_measurements_csv(args.measurements)
    anchors = read_positions_csv(args.anchors) if args.anchors else None
    if options.frame == "absolute" and len(anchors or {}) < 3:
        where = args.anchors or "--anchors"
        raise InputFileError(where, f"the absolute frame needs at least 3 anchors, got {len(anchors or {})}")
    try:
        measurements = Measurements.from_samples(samples, calibration)
        if anchors:
            for node_id in anchors:
                if not (measurements.node_ids == node_id).any():
                    raise InputFileError(args.anchors, f"sensor {node_id} has no measurements", field="id")
        positions = locate(measurements, calibration, anchors=anchors, options=options)
    except MeasurementError as err:
        raise InputFileError(args.measurements, str(err)) from None
    text = positions_text(positions.to_json())
    if args.output is None:
        sys.stdout.write(text)
        return 0
    try:
        with open(args.output, "w", encoding="utf-8") as stream:
            stream.write(text)
    except OSError as err:
        raise UsageError(f"{args.output}: cannot write: {err.strerror or err}") from None
    return 0
