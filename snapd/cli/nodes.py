"""`snapd nodes`: the sensors the daemon knows, with their state, battery and last report."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from snapd.cli.client import Client, add_connection_options, resolve_target
from snapd.cli.table import print_json, table, when

HEADERS = ("id", "state", "rssi", "battery_mv", "tx_power", "fw", "last_seen", "note")


def configure(parser: argparse.ArgumentParser) -> None:
    add_connection_options(parser)


def execute(args: argparse.Namespace) -> int:
    found: dict[str, Any] = Client(resolve_target(args)).get("/nodes")
    if args.json:
        print_json(found)
        return 0
    nodes = found.get("nodes", [])
    if not nodes:
        sys.stdout.write("no sensors known yet (the daemon discovers them when its link is up)\n")
        return 0
    sys.stdout.write(table(HEADERS, [node_row(n) for n in nodes]))
    return 0


def node_row(n: dict[str, Any]) -> list[object]:
    note = "relay" if n.get("relay") else ""
    if n.get("warning"):
        note = f"{note}; {n['warning']}" if note else n["warning"]
    return [
        n.get("id"),
        n.get("state"),
        n.get("rssi_kind"),
        n.get("battery_mv"),
        n.get("tx_power"),
        n.get("fw_version"),
        when(n.get("last_seen")),
        note or None,
    ]
