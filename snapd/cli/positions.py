"""`snapd positions [--watch]`: the daemon's latest positions as a table (or its JSON), once or
as they change (the event stream, like gpspipe/cgps for gpsd)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any

from snapd.cli.client import Client, DaemonUnreachable, add_connection_options, resolve_target
from snapd.cli.table import print_json, table, when
from snapd.errors import UsageError

# The 95 % ellipse's semi-axes; then, when the data leave the relative frame's reflection open,
# the sensor's second place (its mirror image across the x axis) and the probability it is there.
HEADERS = (
    "id",
    "x_m",
    "y_m",
    "semi_major_m",
    "semi_minor_m",
    "localizable",
    "flags",
    "mirror_x_m",
    "mirror_y_m",
    "mirror_p",
)
CHI2_95_2D = 5.991  # the chi-square quantile for 2 degrees of freedom at 95 %
RECONNECT_FOR_S = 120.0  # a watch waits this long for a daemon that went away (a restart), by default
CLEAR = "\x1b[H\x1b[2J"


def configure(parser: argparse.ArgumentParser) -> None:
    add_connection_options(parser)
    parser.add_argument(
        "--watch",
        action="store_true",
        help="follow the event stream: a new table (or, with --json or into a pipe, one JSON line)"
        " each time the positions change; Ctrl-C stops",
    )
    parser.add_argument("--count", type=int, metavar="N", help="with --watch: stop after N updates")
    parser.add_argument(
        "--reconnect-for",
        type=float,
        metavar="SECONDS",
        default=RECONNECT_FOR_S,
        help="with --watch: how long to wait for a daemon that went away (a restart) before giving up"
        f" (default {RECONNECT_FOR_S:g})",
    )
    parser.add_argument("--round", type=int, metavar="ID", help="that round's final positions instead")


def execute(args: argparse.Namespace) -> int:
    if args.count is not None and args.count < 1:
        raise UsageError(f"--count must be at least 1, not {args.count}")
    if args.count is not None and not args.watch:
        raise UsageError("--count goes with --watch")
    if not args.reconnect_for > 0:
        raise UsageError(f"--reconnect-for must be a positive number of seconds, not {args.reconnect_for:g}")
    if args.reconnect_for != RECONNECT_FOR_S and not args.watch:
        raise UsageError("--reconnect-for goes with --watch")
    if args.round is not None and args.watch:
        raise UsageError("--round shows a finished round's positions; --watch follows the latest")
    if args.round is not None and args.round < 1:
        raise UsageError(f"--round must be a round id (1 or more), not {args.round}")
    client = Client(resolve_target(args))
    if args.watch:
        return watch(client, args)
    doc = client.get(f"/rounds/{args.round}/positions" if args.round is not None else "/positions")
    if args.json:
        print_json(doc)
    else:
        sys.stdout.write(render(doc))
    return 0


def semi_axes(cov: list[list[float]]) -> tuple[float, float]:
    """The 95 % confidence ellipse's semi-axes (major, minor) in metres, from the 2x2 covariance."""
    a, b, d = cov[0][0], (cov[0][1] + cov[1][0]) / 2.0, cov[1][1]
    mean, spread = (a + d) / 2.0, math.hypot((a - d) / 2.0, b)
    big, small = mean + spread, max(mean - spread, 0.0)
    return math.sqrt(CHI2_95_2D * max(big, 0.0)), math.sqrt(CHI2_95_2D * small)


def render(doc: dict[str, Any]) -> str:
    nodes = doc.get("nodes", [])
    if doc.get("stage") == "none" or not nodes:
        return "no positions yet (a round makes them: snapd rounds start)\n"
    frame = doc.get("frame")
    head = f"{doc.get('stage')} positions of round {doc.get('round')}, {frame} frame"
    if frame == "relative":
        head += " (sensor 1 at the origin, sensor 2 on +x, sensor 3 above)"
    head += f", {when(doc.get('updated_at'))}\n"
    calibration = doc.get("calibration")
    if isinstance(calibration, dict) and calibration.get("source"):
        head += f"calibration: {calibration['source']}\n"
    rows = []
    for n in nodes:
        major, minor = semi_axes(n.get("cov", [[0.0, 0.0], [0.0, 0.0]]))
        mirror = n.get("mirror") if isinstance(n.get("mirror"), dict) else {}
        rows.append(
            [
                n.get("id"),
                n.get("x"),
                n.get("y"),
                major,
                minor,
                n.get("localizable"),
                ",".join(n.get("flags", [])) or None,
                mirror.get("x"),
                mirror.get("y"),
                mirror.get("p"),
            ]
        )
    out = head + table(HEADERS, rows)
    if any(row[-1] is not None for row in rows):
        out += (
            "mirror: the mirror image of the layout fits the readings nearly as well; each sensor with"
            " mirror_p is there with that probability (its 95 % region: both ellipses)\n"
        )
    return out


def watch(client: Client, args: argparse.Namespace) -> int:
    """The current positions, then each new one; reopens a dropped stream from the last id."""
    lines = args.json or not sys.stdout.isatty()
    clear = not lines
    shown = 0

    def show(doc: dict[str, Any]) -> bool:
        nonlocal shown
        if lines:
            sys.stdout.write(json.dumps(doc, separators=(",", ":")) + "\n")
        else:
            sys.stdout.write((CLEAR if clear else "") + render(doc))
        sys.stdout.flush()
        shown += 1
        return args.count is not None and shown >= args.count

    last_id: str | None = None
    fetch = True
    down_since: float | None = None
    while True:
        try:
            for event in client.events(last_id):
                down_since = None
                if event.kind == "open":
                    # The stream is open: read the state now (what changes after it comes on the
                    # stream), unless the stream resumes from an event already shown.
                    last_id = event.id or last_id
                    if fetch:
                        fetch = False
                        if show(client.get("/positions")):
                            return 0
                    continue
                if event.id:
                    last_id = event.id
                if event.kind == "reset":
                    fetch = True
                    break
                if event.kind == "positions" and isinstance(event.data, dict) and show(event.data):
                    return 0
            else:
                # The daemon ended the stream: reopen it from the last id (with none yet, read
                # the state again, since what passed meanwhile cannot be replayed).
                fetch = fetch or last_id is None
                time.sleep(0.5)
        except DaemonUnreachable:
            if shown == 0:
                raise  # no daemon to begin with: say so at once
            now = time.monotonic()
            if down_since is None:
                down_since = now
                sys.stderr.write(f"snapd positions: lost the daemon at {client.target.url}; reconnecting\n")
            if now - down_since > args.reconnect_for:
                raise
            time.sleep(1.0)
