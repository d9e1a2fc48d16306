"""A canned daemon for the page tests: the page's own static files plus the daemon's HTTP API
answered from a small in-memory state that each test drives (positions, link state, events).

It lets the page be checked in every state (401, link down, outliers, silent sensors) without
waiting for a real network to get there; the real daemon is exercised in test_page_daemon.py.
"""

from __future__ import annotations

import asyncio
import copy
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from aiohttp import web

import snapd

STATIC_DIR = Path(snapd.__file__).parent / "http" / "static"

# Five sensors laid out like the paper's first experiment (6 x 7 m), in the relative frame,
# plus a sixth that went silent before it was ever localized.
TRUTH = [
    {"id": 1, "x": 1.0, "y": 1.0},
    {"id": 2, "x": 6.0, "y": 1.0},
    {"id": 3, "x": 5.5, "y": 7.0},
    {"id": 4, "x": 1.5, "y": 6.5},
    {"id": 5, "x": 3.5, "y": 4.0},
]


def positions_json(shift: float = 0.0) -> dict[str, Any]:
    """Positions close to TRUTH moved to the relative frame; sensor 3 moves by `shift` metres in x."""
    return {
        "frame": "relative",
        "stage": "final",
        "round": 1,
        "updated_at": "2026-12-12T08:30:00Z",
        "nodes": [
            {"id": 1, "x": 0.0, "y": 0.0, "cov": [[0.0, 0.0], [0.0, 0.0]], "localizable": True, "flags": []},
            {"id": 2, "x": 5.1, "y": 0.0, "cov": [[0.09, 0.0], [0.0, 0.0]], "localizable": True, "flags": []},
            {
                "id": 3,
                "x": 4.3 + shift,
                "y": 6.1,
                "cov": [[0.25, 0.12], [0.12, 0.16]],
                "localizable": True,
                "flags": [],
            },
            {
                "id": 4,
                "x": 0.6,
                "y": 5.4,
                "cov": [[0.64, -0.2], [-0.2, 0.3]],
                "localizable": False,
                "flags": ["flip_ambiguous"],
                "flag_reasons": {
                    "flip_ambiguous": "its mirror image across its neighbours fits the readings nearly as well"
                },
                "crb_m": 0.41,
            },
            {
                "id": 5,
                "x": 3.9,
                "y": 2.2,
                "cov": [[0.5, 0.0], [0.0, 0.5]],
                "localizable": True,
                "flags": ["outlier", "biased"],
                "flag_reasons": {
                    "outlier": "its readings disagree with the model more than chance allows (residual RMS 3.2 sigma)",
                    "biased": "its radio is off the calibration: transmits +6.1 dB (std 1.2 dB), receives +0.3 dB",
                },
                "crb_m": 0.35,
                "offset_db": 6.4,
                "offsets": {
                    "total_db": 6.4,
                    "total_std_db": 1.3,
                    "tx_db": 6.1,
                    "rx_db": 0.3,
                    "tx_std_db": 1.2,
                    "rx_std_db": 1.1,
                },
                "residual_rms": 3.2,
            },
        ],
        "scale_known": True,
        "reflection_p": 0.04,
        "info": {},
    }


def mirrored_positions() -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """What the real estimator and the one writer serve for six sensors whose relative frame's
    reflection the data do not fix (sensor 3 close to the line through sensors 1 and 2): every
    sensor off the x axis has a ``mirror``. Returns the positions JSON and the truth."""
    import numpy as np

    from snapd.domain import CalibrationOrigin, CalibrationSource
    from snapd.estimator import Calibration, locate
    from snapd.estimator.synthetic import random_layout, simulate
    from snapd.formats import from_estimate, positions_to_dict

    cal = Calibration(a=-25.0, c=-40.0, sigma_db=4.0)
    rng = np.random.default_rng(3)
    truth = random_layout(6, 8.0, rng)
    truth[2] = truth[0] + 0.6 * (truth[1] - truth[0]) + np.array([0.0, 0.3])
    meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng, samples=3)
    origin = CalibrationOrigin(CalibrationSource.SCENARIO, "mirror")
    served = from_estimate(locate(meas, cal), stage="final", calibration=cal, origin=origin, round_id=1)
    points = [{"id": k + 1, "x": float(x), "y": float(y)} for k, (x, y) in enumerate(truth)]
    return positions_to_dict(served), points


NODES = [
    {"id": i, "state": "idle", "last_seen": "2026-12-12T08:30:00Z", "battery_mv": 2950 + i}
    for i in range(1, 6)
] + [{"id": 6, "state": "failed", "last_seen": "2026-12-12T08:00:00Z", "battery_mv": 2400}]

CALIBRATION = {
    "unit": "dbm",
    "a": -23.0,
    "b": 1.0,
    "c": -37.7,
    "sigma_db": 3.9,
    "nodes": {"5": {"a": None, "b": None, "c": -41.0, "tx_offset_db": 0.0}},
}


def samples() -> list[dict[str, Any]]:
    """Two samples per directed link between sensors 1-5, from the calibration's model at TRUTH."""
    out: list[dict[str, Any]] = []
    seq = 0
    for a in TRUTH:
        for b in TRUTH:
            if a["id"] == b["id"]:
                continue
            d = ((a["x"] - b["x"]) ** 2 + (a["y"] - b["y"]) ** 2) ** 0.5
            rssi = -23.0 * math.log10(d) - 37.7
            for delta in (-1.0, 1.0):
                seq += 1
                out.append(
                    {
                        "tx": a["id"],
                        "rx": b["id"],
                        "rssi": round(rssi + delta, 1),
                        "kind": "dbm",
                        "seq": seq,
                        "t": 0,
                    }
                )
    return out


@dataclass
class CannedDaemon:
    """The state behind the canned API; tests mutate it and publish events."""

    token: str | None = None
    link: str = "up"
    link_reason: str | None = None  # as a real daemon's health: why the link is down
    truth: bool = True
    truth_positions: list[dict[str, Any]] = field(default_factory=lambda: copy.deepcopy(TRUTH))
    positions: dict[str, Any] = field(default_factory=positions_json)
    nodes: list[dict[str, Any]] = field(default_factory=lambda: copy.deepcopy(NODES))
    rounds: list[dict[str, Any]] = field(default_factory=list)
    anchors: list[dict[str, Any]] = field(default_factory=list)
    posts: list[tuple[str, dict[str, Any], str | None]] = field(default_factory=list)
    # A start refused with this 409 detail whatever the rounds listed say (another client's round
    # the page has not heard of yet: the page's own reads cannot race the refusal).
    refuse_start: str | None = None
    subscribers: list[asyncio.Queue[tuple[str, Any] | None]] = field(default_factory=list)

    def publish(self, kind: str, data: Any) -> None:
        """Sends one server-sent event to every open stream."""
        for queue in self.subscribers:
            queue.put_nowait((kind, data))

    async def wait_subscribed(self, count: int = 1) -> None:
        """Returns once `count` event streams are open (bounded: 200 tries of 25 ms)."""
        for _ in range(200):
            if len(self.subscribers) >= count:
                return
            await asyncio.sleep(0.025)
        raise AssertionError("the page never opened the event stream")

    # --- handlers
    async def index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def health(self, request: web.Request) -> web.Response:
        serial = "sim://paper-exp1" if self.truth else "/dev/ttyUSB0"
        health = {"status": "ok", "link": self.link, "serial": serial, "link_reason": self.link_reason}
        return web.json_response(health)

    async def get_nodes(self, request: web.Request) -> web.Response:
        return web.json_response(self.nodes)

    async def get_positions(self, request: web.Request) -> web.Response:
        return web.json_response(self.positions)

    async def get_rounds(self, request: web.Request) -> web.Response:
        return web.json_response(self.rounds)

    def _round(self, request: web.Request) -> dict[str, Any]:
        wanted = int(request.match_info["id"])
        for r in self.rounds:
            if r["id"] == wanted:
                return r
        raise web.HTTPNotFound(text=json.dumps({"error": "no such round"}), content_type="application/json")

    async def get_round(self, request: web.Request) -> web.Response:
        return web.json_response(self._round(request))

    def _authorized(self, request: web.Request) -> bool:
        return self.token is None or request.headers.get("Authorization") == f"Bearer {self.token}"

    async def post_round(self, request: web.Request) -> web.Response:
        body = await request.json()
        self.posts.append(("start", body, request.headers.get("Authorization")))
        if not self._authorized(request):
            return web.json_response(
                {"error": "unauthorized", "detail": "a bearer token is needed"}, status=401
            )
        if self.refuse_start is not None:
            return web.json_response({"error": "conflict", "detail": self.refuse_start}, status=409)
        if any(r["state"] in ("pending", "running") for r in self.rounds):
            return web.json_response({"error": "conflict", "detail": "a round is running"}, status=409)
        nodes = len(self.positions["nodes"])
        r = {
            "id": len(self.rounds) + 1,
            "state": "running",
            "progress": {"nodes_total": nodes, "nodes_done": 0},
        }
        self.rounds.append(r)
        return web.json_response({"id": r["id"], "state": "running"}, status=202)

    async def stop_round(self, request: web.Request) -> web.Response:
        self.posts.append(("stop", {}, request.headers.get("Authorization")))
        if not self._authorized(request):
            return web.json_response({"error": "unauthorized"}, status=401)
        r = self._round(request)
        r["state"] = "stopped"
        self.publish("round", r)
        return web.json_response(r)

    async def calibration(self, request: web.Request) -> web.Response:
        return web.json_response(CALIBRATION)

    async def get_anchors(self, request: web.Request) -> web.Response:
        return web.json_response(self.anchors)

    async def measurements(self, request: web.Request) -> web.Response:
        rows = samples()
        after = int(request.query.get("after", "0"))
        limit = int(request.query.get("limit", "100"))
        page = rows[after : after + limit]
        nxt = after + limit if after + limit < len(rows) else None
        return web.json_response(
            {"round": int(request.query["round"]), "total": len(rows), "samples": page, "next": nxt}
        )

    async def sim_truth(self, request: web.Request) -> web.Response:
        if not self.truth:
            return web.json_response({"error": "not a simulation"}, status=404)
        return web.json_response(self.truth_positions)

    async def events(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache"}
        )
        await response.prepare(request)
        queue: asyncio.Queue[tuple[str, Any] | None] = asyncio.Queue()
        self.subscribers.append(queue)
        try:
            await response.write(b": hello\n\n")
            while (item := await queue.get()) is not None:
                kind, data = item
                await response.write(f"event: {kind}\ndata: {json.dumps(data)}\n\n".encode())
        except ConnectionResetError:
            pass
        finally:
            self.subscribers.remove(queue)
        return response

    def end_streams(self) -> None:
        """Ends every open event stream (as a restarting daemon or a proxy timeout would)."""
        for queue in self.subscribers:
            queue.put_nowait(None)

    async def _close_streams(self, app: web.Application) -> None:
        self.end_streams()

    def app(self) -> web.Application:
        """The aiohttp application: `/`, `/static/`, and `/api/v1/...`."""
        app = web.Application()
        app.on_shutdown.append(self._close_streams)
        r = app.router
        r.add_get("/", self.index)
        r.add_static("/static/", STATIC_DIR)
        r.add_get("/api/v1/health", self.health)
        r.add_get("/api/v1/nodes", self.get_nodes)
        r.add_get("/api/v1/positions", self.get_positions)
        r.add_get("/api/v1/rounds", self.get_rounds)
        r.add_post("/api/v1/rounds", self.post_round)
        r.add_get("/api/v1/rounds/{id}", self.get_round)
        r.add_post("/api/v1/rounds/{id}/stop", self.stop_round)
        r.add_get("/api/v1/calibration", self.calibration)
        r.add_get("/api/v1/anchors", self.get_anchors)
        r.add_get("/api/v1/measurements", self.measurements)
        r.add_get("/api/v1/sim/truth", self.sim_truth)
        r.add_get("/api/v1/events", self.events)
        return app
