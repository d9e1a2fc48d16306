"""`snapd rounds start|stop|list`: run the daemon's rounds from the shell."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from snapd.cli.client import Client, add_connection_options, resolve_target
from snapd.cli.table import print_json, table, when
from snapd.errors import UsageError

HEADERS = ("id", "state", "reason", "sensors", "samples", "polls", "continuous", "started", "ended")


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=type(parser))
    sub.required = True
    start = sub.add_parser("start", help="start a round (the daemon's defaults for what is not given)")
    start.add_argument("--polls", type=int, help="POLLs per peer in each sweep")
    start.add_argument("--give-up", type=int, metavar="N", help="skip a peer after N misses")
    start.add_argument("--continuous", action="store_true", help="repeat rounds until stopped")
    stop = sub.add_parser("stop", help="stop a round (default: the one running)")
    stop.add_argument("id", nargs="?", type=int, help="the round's id")
    listing = sub.add_parser("list", help="the stored rounds, newest first")
    listing.add_argument("--limit", type=int, default=20, help="how many (default 20; --all for every one)")
    listing.add_argument("--all", action="store_true", help="every stored round (follows the pages)")
    for each in (start, stop, listing):
        add_connection_options(each)


def execute(args: argparse.Namespace) -> int:
    client = Client(resolve_target(args))
    if args.action == "start":
        body = {"continuous": args.continuous}
        if args.polls is not None:
            body["polls"] = args.polls
        if args.give_up is not None:
            body["give_up"] = args.give_up
        started: dict[str, Any] = client.post("/rounds", body)
        _say(args, started, f"round {started['id']} {started['state']}")
        return 0
    if args.action == "stop":
        round_id = args.id
        if round_id is None:
            round_id = client.get("/health").get("round")
            if round_id is None:
                raise UsageError("no round is running (name one: snapd rounds stop ID)")
        stopped: dict[str, Any] = client.post(f"/rounds/{round_id}/stop")
        _say(args, stopped, f"round {stopped['id']} {stopped['state']}" + _reason(stopped))
        return 0
    return _list(client, args)


def _reason(r: dict[str, Any]) -> str:
    return f" ({r['reason']})" if r.get("reason") else ""


def _say(args: argparse.Namespace, body: dict[str, Any], text: str) -> None:
    if args.json:
        print_json(body)
    else:
        sys.stdout.write(text + "\n")


def _list(client: Client, args: argparse.Namespace) -> int:
    if args.limit < 1:
        raise UsageError(f"--limit must be at least 1, not {args.limit}")
    rounds: list[dict[str, Any]] = []
    after: str | None = None
    total = 0
    while True:
        page: dict[str, Any] = client.get(
            "/rounds", limit=min(args.limit, 1000) if not args.all else 1000, after=after
        )
        rounds.extend(page.get("rounds", []))
        total = int(page.get("total", len(rounds)))
        after = page.get("next")
        if after is None or (not args.all and len(rounds) >= args.limit):
            break
    if not args.all:
        rounds = rounds[: args.limit]
    if args.json:
        print_json({"rounds": rounds, "total": total})
        return 0
    if not rounds:
        sys.stdout.write("no rounds yet (start one: snapd rounds start)\n")
        return 0
    sys.stdout.write(table(HEADERS, [round_row(r) for r in rounds]))
    if len(rounds) < total:
        sys.stdout.write(f"({len(rounds)} of {total} rounds; --limit N or --all for more)\n")
    return 0


def round_row(r: dict[str, Any]) -> list[object]:
    p = r.get("progress", {})
    return [
        r.get("id"),
        r.get("state"),
        r.get("reason"),
        f"{p.get('nodes_done')}/{p.get('nodes_total')}",
        p.get("samples"),
        r.get("polls"),
        r.get("continuous"),
        when(r.get("started_at")),
        when(r.get("ended_at")),
    ]
