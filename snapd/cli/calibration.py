"""`snapd calibration show|set FILE|reset`: the calibration the daemon uses, replace it with a
calibration TOML, or go back to the scenario's or default one."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from snapd.cli.client import ApiFailure, Client, add_connection_options, resolve_target
from snapd.cli.table import cell_text, pairs, print_json, table
from snapd.errors import SnapdError


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=type(parser))
    sub.required = True
    show = sub.add_parser("show", help="the calibration in use")
    put = sub.add_parser("set", help="use this calibration TOML (checked here first); the daemon keeps it")
    put.add_argument("file", metavar="FILE", help="a calibration TOML (snapd calibrate writes one)")
    reset = sub.add_parser(
        "reset",
        help="forget the one set: back to the one handed over (--calibration), the scenario's or the default",
    )
    for each in (show, put, reset):
        add_connection_options(each)


def execute(args: argparse.Namespace) -> int:
    client = Client(resolve_target(args))
    if args.action == "set":
        # The daemon's own reader: a bad file is refused here with its line, before any request.
        from snapd.formats import calibration_to_dict, read_calibration_toml

        used = client.put("/calibration", calibration_to_dict(read_calibration_toml(args.file)))
    elif args.action == "reset":
        try:
            used = client.delete("/calibration")
        except ApiFailure as err:
            if err.status == 405:
                raise SnapdError(
                    f"the daemon at {client.target.url} cannot reset its calibration (DELETE"
                    " /api/v1/calibration: 405, an older snapd): set one with snapd calibration set FILE"
                ) from None
            raise
    else:
        used = client.get("/calibration")
    if args.json:
        print_json(used)
        return 0
    # Where it came from: the daemon's health says (a daemon before that field: not shown).
    origin = client.get("/health").get("calibration")
    if isinstance(origin, dict) and origin.get("source"):
        name = f" ({origin['name']})" if origin.get("name") else ""
        used = {**used, "source": f"{origin['source']}{name}"}
    sys.stdout.write(render(used))
    return 0


def render(cal: dict[str, Any]) -> str:
    unit = cal.get("unit")
    rssi_unit = "dBm" if unit == "dbm" else "ADC counts" if unit == "adc" else str(unit)
    sigma = cal.get("sigma_db", cal.get("sigma"))
    rows: list[tuple[str, object]] = [
        ("model", "s = a log10(b d) + c  (s: RSSI, d: metres)"),
        ("unit", f"{unit} ({rssi_unit})"),
        ("a", cal.get("a")),
        ("b", cal.get("b")),
        ("c", f"{cell_text(cal.get('c'))} {rssi_unit} (the RSSI at 1/b m)"),
        ("sigma", f"{cell_text(sigma)} {'dB' if unit == 'dbm' else rssi_unit} (shadowing, one reading)"),
    ]
    if cal.get("source"):
        rows.append(("source", cal["source"]))
    text = pairs(rows)
    nodes = cal.get("nodes") or {}
    if nodes:
        heads = ("sensor", "a", "b", "c", "tx_offset_db")
        body = [
            [k, v.get("a"), v.get("b"), v.get("c"), v.get("tx_offset_db")]
            for k, v in sorted(nodes.items(), key=lambda kv: int(kv[0]))
        ]
        text += "\nper-sensor overrides:\n" + table(heads, body)
    return text
