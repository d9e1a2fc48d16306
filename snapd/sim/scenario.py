"""Scenario files: one simulated environment, its sensors, faults and calibration (TOML).

A scenario is a TOML document with the tables ``[scenario]``, ``[radio]`` (and
``[[radio.walls]]``), ``[timing]``, ``[[nodes]]`` or ``[generate]``, ``[[faults]]`` and
``[calibration]`` (the calibration TOML of docs/formats.md). ``docs/simulator.md`` lists every key.
Every problem raises ``InputFileError`` naming the file, the key and what is wrong.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from snapd.errors import InputFileError
from snapd.estimator import Calibration
from snapd.formats import PositionRow, calibration_from_dict
from snapd.sim.faults import Fault, parse_faults
from snapd.sim.radio import RadioParams, Wall
from snapd.sim.tables import TableReader

RSSI_KINDS = ("dbm", "adc")
BANDS_MHZ = (315, 433, 868, 915, 2400)


@dataclass(frozen=True, slots=True)
class NodeSpec:
    """One sensor: where it is (or the path it walks), its battery and its radio power."""

    id: int
    x: float
    y: float
    battery_mv: int = 3000
    tx_power: int = 0x80
    path: tuple[tuple[float, float, float], ...] = ()
    """Way points (t, x, y), t ascending in simulated seconds; linear in between."""
    loop: bool = False
    """Walk the path again and again (else stay at its last point)."""
    drain_mv_per_h: float = 0.0
    """How fast the battery runs down: CC1000 ADC readings of the same signal rise as it does."""
    protocol: int = 1
    """The protocol version the sensor speaks: 1, or 2 (channels, docs/protocol.md section 7)."""

    def battery_at(self, t: float) -> int:
        """Supply voltage (mV) at simulated time ``t``; a Mica2 browns out near 1.8 V."""
        return max(1800, round(self.battery_mv - self.drain_mv_per_h * t / 3600.0))

    def position(self, t: float) -> tuple[float, float]:
        x, y = self.positions(np.array([t]))[0]
        return (float(x), float(y))

    def positions(self, t: np.ndarray[Any, np.dtype[np.float64]]) -> np.ndarray[Any, np.dtype[np.float64]]:
        """Positions at the times ``t`` (any shape), shape ``t.shape + (2,)``."""
        if not self.path:
            out = np.empty((*t.shape, 2))
            out[..., 0] = self.x
            out[..., 1] = self.y
            return out
        ts = np.array([p[0] for p in self.path])
        tt = t
        if self.loop and ts[-1] > ts[0]:
            tt = ts[0] + np.mod(t - ts[0], ts[-1] - ts[0])
        xs = np.interp(tt, ts, [p[1] for p in self.path])
        ys = np.interp(tt, ts, [p[2] for p in self.path])
        return np.stack([xs, ys], axis=-1)


@dataclass(frozen=True, slots=True)
class Timing:
    """Delays inside the motes (milliseconds) and their queues."""

    processing_ms: float = 1.0
    """From a frame's arrival to the answer being ready."""
    turnaround_ms: float = 1.5
    """A passive sensor's time from a POLL to starting its POLL_REPLY."""
    mac_backoff_ms: float = 5.0
    """CSMA: a random wait of 0..this before a transmission starts."""
    ack_delay_max_ms: float = 20.0
    """ACKs to a broadcast wait a random 0..this (docs/protocol.md 6)."""
    mac_retries: int = 3
    """Link-layer resends of a unicast radio frame that was not acknowledged."""
    uplink_queue: int = 64
    """Frames the relay buffers for the serial port; more are dropped (and counted)."""


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str
    source: str
    description: str
    relay: int
    rssi_kind: str
    seed: int
    time_scale: float
    baudrate: int
    group: int
    channel: int
    """The home channel: where every mote powers up and returns to."""
    channels: tuple[int, ...]
    """The channels the motes' radio can tune to (the home channel first)."""
    area: tuple[float, float]
    offline: bool
    """True for fields too large for the single-hop protocol: measurements only."""
    nodes: tuple[NodeSpec, ...]
    radio: RadioParams
    timing: Timing
    faults: tuple[Fault, ...]
    calibration: Calibration

    @property
    def node_ids(self) -> list[int]:
        return [n.id for n in self.nodes]

    def node(self, node_id: int) -> NodeSpec:
        for n in self.nodes:
            if n.id == node_id:
                return n
        raise KeyError(node_id)

    def truth(self, t: float = 0.0) -> dict[int, tuple[float, float]]:
        """True positions at simulated time ``t``."""
        return {n.id: n.position(t) for n in self.nodes}

    def truth_rows(self, step_s: float = 1.0, until_s: float | None = None) -> list[PositionRow]:
        """Positions CSV rows: one per static sensor; moving ones every ``step_s`` along their path."""
        rows: list[PositionRow] = []
        moving = [n for n in self.nodes if n.path]
        for n in self.nodes:
            if not n.path:
                rows.append(PositionRow(id=n.id, x=n.x, y=n.y, t=0.0 if moving else None))
                continue
            end = until_s if until_s is not None else n.path[-1][0]
            for t in np.arange(0.0, end + step_s / 2, step_s):
                x, y = n.position(float(t))
                rows.append(PositionRow(id=n.id, x=x, y=y, t=round(float(t), 6)))
        return rows


_TOP = {"scenario", "radio", "timing", "nodes", "generate", "faults", "calibration"}
_SCENARIO_KEYS = {
    "name", "description", "relay", "rssi_kind", "seed", "time_scale", "baudrate", "group", "channel",
    "area", "offline", "protocol", "channels",
}  # fmt: skip
_NODE_KEYS = {"id", "x", "y", "battery_mv", "tx_power", "path", "loop", "drain_mv_per_h", "protocol"}
PROTOCOLS = (1, 2)
_GENERATE_KEYS = {"count", "width", "height", "min_spacing", "battery_mv", "tx_power"}
_WALL_KEYS = {"x1", "y1", "x2", "y2", "loss_db"}


def _radio(source: str, raw: Any) -> RadioParams:
    allowed = {f.name for f in fields(RadioParams)}
    r = TableReader(source, "radio", raw, allowed)
    defaults = RadioParams()
    values: dict[str, Any] = {}
    for f in fields(RadioParams):
        if f.name == "walls" or not r.has(f.name):
            continue
        default = getattr(defaults, f.name)
        if isinstance(default, int):
            values[f.name] = r.integer(f.name, default, lo=0, hi=10_000 if f.name == "band_mhz" else 1000)
        else:
            lo = 0.0 if f.name.endswith(("_db", "_s")) or f.name == "n_p" else -math.inf
            values[f.name] = r.number(f.name, default, lo=lo)
    for key in ("fading_tau_s", "drift_tau_s", "loss_width_db", "n_p"):
        if key in values and values[key] <= 0.0:
            raise r.fail(key, "must be positive")
    if not 0.0 <= values.get("channel_shared", 0.5) <= 1.0:
        raise r.fail("channel_shared", "must be a share between 0 and 1")
    if values.get("band_mhz", 433) not in BANDS_MHZ:
        raise r.fail("band_mhz", f"must be one of {', '.join(map(str, BANDS_MHZ))}")
    walls = raw.get("walls", [])
    if not isinstance(walls, list):
        raise r.fail("walls", "must be an array of tables ([[radio.walls]])")
    wall_list: list[Wall] = []
    for k, w in enumerate(walls):
        wr = TableReader(source, f"radio.walls[{k}]", w, _WALL_KEYS)
        wall_list.append(
            Wall(
                x1=wr.number("x1"),
                y1=wr.number("y1"),
                x2=wr.number("x2"),
                y2=wr.number("y2"),
                loss_db=wr.number("loss_db", 6.0, lo=0),
            )
        )
    return RadioParams(**values, walls=tuple(wall_list))


def _path(r: TableReader) -> tuple[tuple[float, float, float], ...]:
    raw = r.table.get("path", [])
    if not isinstance(raw, list):
        raise r.fail("path", "must be an array of [t, x, y] points")
    points: list[tuple[float, float, float]] = []
    for k, p in enumerate(raw):
        ok = isinstance(p, list) and len(p) == 3
        ok = ok and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in p
        )
        if not ok:
            raise r.fail("path", f"point {k} must be [t, x, y] in numbers, not {p!r}")
        if points and p[0] <= points[-1][0]:
            raise r.fail("path", f"point {k}: t = {p[0]} does not come after t = {points[-1][0]}")
        points.append((float(p[0]), float(p[1]), float(p[2])))
    return tuple(points)


def _nodes(source: str, raw: Any, protocol: int) -> list[NodeSpec]:
    if not isinstance(raw, list):
        raise InputFileError(source, "must be an array of tables ([[nodes]])", field="nodes")
    out: list[NodeSpec] = []
    for k, table in enumerate(raw):
        r = TableReader(source, f"nodes[{k}]", table, _NODE_KEYS)
        path = _path(r)
        # A walking sensor starts where its path does unless x, y say otherwise.
        x = r.number("x", path[0][1] if path else None)
        y = r.number("y", path[0][2] if path else None)
        out.append(
            NodeSpec(
                id=r.integer("id", None, lo=1, hi=0xFFFE),
                x=x,
                y=y,
                battery_mv=r.integer("battery_mv", 3000, lo=1800, hi=3600),
                tx_power=r.integer("tx_power", 0x80, lo=1, hi=255),
                path=path,
                loop=r.boolean("loop", False),
                drain_mv_per_h=r.number("drain_mv_per_h", 0.0, lo=0.0, hi=10_000.0),
                protocol=_protocol(r, protocol),
            )
        )
    return out


def _protocol(r: TableReader, default: int) -> int:
    value = r.integer("protocol", default, lo=1, hi=255)
    if value not in PROTOCOLS:
        raise r.fail("protocol", f"must be 1 or 2, not {value}")
    return value


def _channels(s: TableReader, home: int) -> tuple[int, ...]:
    raw = s.table.get("channels", [home])
    ok = isinstance(raw, list) and raw and all(isinstance(c, int) and not isinstance(c, bool) for c in raw)
    if not ok:
        raise s.fail("channels", f"must be a list of channel numbers 1..255, not {raw!r}")
    bad = [c for c in raw if not 1 <= c <= 255]
    if bad:
        raise s.fail("channels", f"{bad[0]} is not a channel (1..255)")
    if len(set(raw)) != len(raw):
        raise s.fail("channels", "a channel appears twice")
    if home not in raw:
        raise s.fail("channels", f"the home channel {home} (scenario.channel) is not among them")
    return (home, *[c for c in raw if c != home])


def _generate(source: str, raw: Any, seed: int, protocol: int) -> list[NodeSpec]:
    """Sensors scattered at random (seeded), at least ``min_spacing`` apart (by rejection)."""
    r = TableReader(source, "generate", raw, _GENERATE_KEYS)
    count = r.integer("count", None, lo=1, hi=65534)
    width = r.number("width", lo=0.1)
    height = r.number("height", lo=0.1)
    spacing = r.number("min_spacing", 0.0, lo=0.0)
    battery = r.integer("battery_mv", 3000, lo=1800, hi=3600)
    power = r.integer("tx_power", 0x80, lo=1, hi=255)
    rng = np.random.default_rng(seed)
    pts: list[tuple[float, float]] = []
    # A grid of cells min_spacing wide: a candidate is checked only against the 3 x 3 cells
    # around its own.
    size = spacing if spacing > 0 else max(width, height)
    grid: dict[tuple[int, int], list[tuple[float, float]]] = {}
    attempts = 0
    while len(pts) < count:
        attempts += 1
        if attempts > 200 * count:
            raise r.fail(
                "min_spacing", f"cannot place {count} sensors {spacing} m apart in {width} x {height} m"
            )
        x, y = float(rng.uniform(0, width)), float(rng.uniform(0, height))
        cx, cy = int(x // size), int(y // size)
        near = [q for dx in (-1, 0, 1) for dy in (-1, 0, 1) for q in grid.get((cx + dx, cy + dy), [])]
        if spacing > 0 and any(math.hypot(x - qx, y - qy) < spacing for qx, qy in near):
            continue
        pts.append((x, y))
        grid.setdefault((cx, cy), []).append((x, y))
    return [
        NodeSpec(id=k + 1, x=x, y=y, battery_mv=battery, tx_power=power, protocol=protocol)
        for k, (x, y) in enumerate(pts)
    ]


def parse_scenario(doc: Mapping[str, Any], source: str) -> Scenario:
    """A Scenario from a parsed TOML document; ``source`` names it in errors."""
    unknown = set(doc) - _TOP
    if unknown:
        raise InputFileError(
            source, f"unknown table(s) {', '.join(sorted(unknown))}", field=sorted(unknown)[0]
        )
    s = TableReader(source, "scenario", doc.get("scenario", {}), _SCENARIO_KEYS)
    seed = s.integer("seed", 1, lo=0)
    if ("nodes" in doc) == ("generate" in doc):
        raise InputFileError(source, "give exactly one of [[nodes]] and [generate]", field="nodes")
    protocol = _protocol(s, 1)
    nodes = (
        _nodes(source, doc["nodes"], protocol)
        if "nodes" in doc
        else _generate(source, doc["generate"], seed, protocol)
    )
    ids = [n.id for n in nodes]
    dup = sorted({i for i in ids if ids.count(i) > 1}) if len(set(ids)) != len(ids) else []
    if dup:
        raise InputFileError(source, f"sensor id {dup[0]} appears twice", field="nodes")
    relay = s.integer("relay", min(ids), lo=1)
    if relay not in ids:
        raise s.fail("relay", f"sensor {relay} is not among the nodes")
    area = s.table.get("area", [0.0, 0.0])
    if not (isinstance(area, list) and len(area) == 2 and all(isinstance(v, int | float) for v in area)):
        raise s.fail("area", f"must be [width, height] in metres, not {area!r}")
    faults = parse_faults(source, doc.get("faults", []))
    for f in faults:
        node = getattr(f, "node", None)
        if node is not None and node not in ids:
            raise InputFileError(
                source, f"fault names sensor {node}, which is not among the nodes", field="faults"
            )
    if "calibration" not in doc:
        raise InputFileError(
            source, "no [calibration] table: a scenario carries its calibration", field="calibration"
        )
    home = s.integer("channel", 1, lo=1, hi=255)
    return Scenario(
        name=s.string("name", Path(source).stem),
        source=source,
        description=s.string("description", ""),
        relay=relay,
        rssi_kind=s.string("rssi_kind", "dbm", RSSI_KINDS),
        seed=seed,
        time_scale=s.number("time_scale", 1.0, lo=1e-3, hi=1e6),
        baudrate=s.integer("baudrate", 57600, lo=300, hi=4_000_000),
        group=s.integer("group", 0x22, hi=255),
        channel=home,
        channels=_channels(s, home),
        area=(float(area[0]), float(area[1])),
        offline=s.boolean("offline", False),
        nodes=tuple(nodes),
        radio=_radio(source, doc.get("radio", {})),
        timing=_timing(source, doc.get("timing", {})),
        faults=faults,
        calibration=calibration_from_dict(_table(source, doc["calibration"], "calibration"), source),
    )


def _table(source: str, raw: Any, name: str) -> Mapping[str, Any]:
    if not isinstance(raw, Mapping):
        raise InputFileError(source, "must be a table", field=name)
    return raw


def _timing(source: str, raw: Any) -> Timing:
    r = TableReader(source, "timing", raw, {f.name for f in fields(Timing)})
    d = Timing()
    return Timing(
        processing_ms=r.number("processing_ms", d.processing_ms, lo=0.0),
        turnaround_ms=r.number("turnaround_ms", d.turnaround_ms, lo=0.0),
        mac_backoff_ms=r.number("mac_backoff_ms", d.mac_backoff_ms, lo=0.0),
        ack_delay_max_ms=r.number("ack_delay_max_ms", d.ack_delay_max_ms, lo=0.0),
        mac_retries=r.integer("mac_retries", d.mac_retries, hi=15),
        uplink_queue=r.integer("uplink_queue", d.uplink_queue, lo=1, hi=100_000),
    )


def _builtin_dir() -> Path:
    return Path(str(resources.files("snapd") / "data" / "scenarios"))


def builtin_scenarios() -> list[str]:
    """The names of the scenarios that ship with snapd."""
    return sorted(p.stem for p in _builtin_dir().glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path. A built-in name wins over a
    file or folder of that name in the working directory unless the argument is a path: it has a
    ``/`` or ends in ``.toml`` (``./hall`` is the file, ``hall`` the built-in scenario)."""
    text_name = str(name_or_path)
    path = Path(text_name)
    is_path = isinstance(name_or_path, Path) or "/" in text_name or text_name.endswith(".toml")
    if not is_path and text_name in builtin_scenarios():
        path = _builtin_dir() / f"{text_name}.toml"
    elif not (is_path or path.exists()):
        raise InputFileError(
            text_name,
            f"no such scenario (built in: {', '.join(builtin_scenarios())}; or give a .toml path)",
        )
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputFileError(str(path), "no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputFileError(str(path), f"cannot read it: {err}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputFileError(str(path), f"not valid TOML: {err}") from None
    return parse_scenario(doc, str(path))
