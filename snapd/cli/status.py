"""`snapd status`: is the daemon up, its link, its sensors, the round that runs and the positions."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from snapd.cli.client import Client, add_connection_options, resolve_target
from snapd.cli.table import duration, pairs, print_json, when


def configure(parser: argparse.ArgumentParser) -> None:
    add_connection_options(parser)


def execute(args: argparse.Namespace) -> int:
    client = Client(resolve_target(args))
    health: dict[str, Any] = client.get("/health")
    running = client.get(f"/rounds/{health['round']}") if health.get("round") is not None else None
    positions: dict[str, Any] = client.get("/positions")
    if args.json:
        print_json({"health": health, "round": running, "positions": _positions_summary(positions)})
        return 0
    sys.stdout.write(pairs(status_rows(client.target.url, health, running, positions)))
    return 0


def _positions_summary(positions: dict[str, Any]) -> dict[str, Any]:
    keys = ("frame", "stage", "round", "updated_at")
    return {**{k: positions.get(k) for k in keys}, "nodes": len(positions.get("nodes", []))}


def status_rows(
    url: str, health: dict[str, Any], running: dict[str, Any] | None, positions: dict[str, Any]
) -> list[tuple[str, object]]:
    rows: list[tuple[str, object]] = [
        ("daemon", f"{url}  snapd {health.get('version')}, up {duration(float(health.get('uptime_s', 0)))}"),
        ("link", f"{health.get('link')}  {health.get('serial')}"),
        ("sensors", health.get("nodes")),
    ]
    origin = health.get("calibration")
    if isinstance(origin, dict) and origin.get("source"):
        text = str(origin["source"]) + (f" ({origin['name']})" if origin.get("name") else "")
        if origin["source"] == "default":
            text += ": the built-in model, so the positions' scale is a guess (snapd calibration set FILE)"
        rows.append(("calibration", text))
    if running is None:
        rows.append(("round", "none running"))
    else:
        p = running.get("progress", {})
        active = f", sensor {p['active']} active" if p.get("active") is not None else ""
        rows.append(
            (
                "round",
                f"{running['id']} {running['state']}: {p.get('nodes_done')}/{p.get('nodes_total')} sensors"
                f"{active}, {p.get('samples')} samples"
                + (" (continuous)" if running.get("continuous") else ""),
            )
        )
    nodes = positions.get("nodes", [])
    if positions.get("stage") == "none" or not nodes:
        rows.append(("positions", "none yet"))
    else:
        placed = sum(1 for n in nodes if n.get("localizable"))
        rows.append(
            (
                "positions",
                f"{positions.get('stage')}, round {positions.get('round')}, {positions.get('frame')} frame,"
                f" {placed} of {len(nodes)} localizable, {when(positions.get('updated_at'))}",
            )
        )
    return rows
