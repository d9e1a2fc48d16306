"""The calibration TOML (and its JSON twin on the API): the RSSI-to-distance model of eq. 1."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from snapd.errors import InputFileError
from snapd.estimator import Calibration, ChannelCalibration, NodeCalibration, Unit, units_per_db
from snapd.formats.cells import read_text
from snapd.formats.measurements import RSSI_KINDS

_CAL_KEYS = {"unit", "a", "b", "c", "sigma_db", "nodes", "channels"}
_NODE_KEYS = {"a", "b", "c", "tx_offset_db"}
_CHANNEL_KEYS = {"c"}


def _number(where: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputFileError(where, f"must be a number, not {value!r}", field=key)
    if not math.isfinite(value):
        raise InputFileError(where, f"must be finite, not {value!r}", field=key)
    return float(value)


def calibration_from_dict(data: Mapping[str, Any], source: str = "calibration") -> Calibration:
    """A Calibration from the ``[calibration]`` table (or the same keys as JSON)."""
    unknown = set(data) - _CAL_KEYS
    if unknown:
        raise InputFileError(source, f"unknown key(s) {', '.join(sorted(unknown))}", field="calibration")
    unit = data.get("unit", "dbm")
    if unit not in RSSI_KINDS:
        raise InputFileError(source, f"{unit!r} is not one of dbm, adc", field="calibration.unit")
    a = _number(source, "calibration.a", data.get("a", -23.0))
    b = _number(source, "calibration.b", data.get("b", 1.0))
    c = _number(source, "calibration.c", data.get("c", -37.7))
    sigma = _number(source, "calibration.sigma_db", data.get("sigma_db", 3.9))
    nodes: dict[int, NodeCalibration] = {}
    raw_nodes = data.get("nodes", {})
    if not isinstance(raw_nodes, Mapping):
        raise InputFileError(source, "must be a table of sensor ids", field="calibration.nodes")
    for key, entry in raw_nodes.items():
        try:
            node_id = int(key)
        except (TypeError, ValueError):
            raise InputFileError(source, f"{key!r} is not a sensor id", field="calibration.nodes") from None
        prefix = f"calibration.nodes.{node_id}"
        if not isinstance(entry, Mapping):
            raise InputFileError(source, "must be a table", field=prefix)
        bad = set(entry) - _NODE_KEYS
        if bad:
            raise InputFileError(source, f"unknown key(s) {', '.join(sorted(bad))}", field=prefix)
        vals = {k: _number(source, f"{prefix}.{k}", v) for k, v in entry.items()}
        nodes[node_id] = NodeCalibration(
            a=vals.get("a"), b=vals.get("b"), c=vals.get("c"), tx_offset_db=vals.get("tx_offset_db", 0.0)
        )
    channels = _channels_from_dict(data.get("channels", {}), source)
    unit_value: Unit = "adc" if unit == "adc" else "dbm"
    cal = Calibration(unit=unit_value, a=a, b=b, c=c, sigma_db=sigma, nodes=nodes, channels=channels)
    return check_calibration(cal, source)


def _channel_label(source: str, key: Any) -> int:
    """A ``[calibration.channels.N]`` table name as a channel label (an integer from 1, as in the
    measurements CSV's ``channel`` column)."""
    text = str(key).strip()
    if isinstance(key, bool) or not text.isdigit():
        raise InputFileError(
            source, f"{key!r} is not a channel label (an integer from 1)", field=f"calibration.channels.{key}"
        )
    label = int(text)
    if label < 1:
        raise InputFileError(
            source, f"{label} is not a channel label (labels start at 1)", field=f"calibration.channels.{key}"
        )
    return label


def _channels_from_dict(raw: Any, source: str) -> dict[int, ChannelCalibration]:
    if not isinstance(raw, Mapping):
        raise InputFileError(source, "must be a table of channel labels", field="calibration.channels")
    out: dict[int, ChannelCalibration] = {}
    for key, entry in raw.items():
        label = _channel_label(source, key)
        prefix = f"calibration.channels.{label}"
        if label in out:
            raise InputFileError(source, f"channel {label} is given twice", field=prefix)
        if not isinstance(entry, Mapping):
            raise InputFileError(source, "must be a table with c", field=prefix)
        bad = set(entry) - _CHANNEL_KEYS
        if bad:
            raise InputFileError(source, f"unknown key(s) {', '.join(sorted(bad))}", field=prefix)
        if "c" not in entry:
            raise InputFileError(source, "needs c (the channel's intercept)", field=f"{prefix}.c")
        out[label] = ChannelCalibration(c=_number(source, f"{prefix}.c", entry["c"]))
    return out


# What a usable calibration is, the same whatever it came from (a file, the API, a fit, the
# store): beyond these bounds a number is a typo or a unit mix-up, and the distances it gives
# overflow or vanish. The API's schema states the same bounds (snapd/http/schema_setup.py).
SLOPE_MAX = 1000.0
"""|a|, in the unit per decade of distance."""
SLOPE_MIN_DB = 1.0
"""|a| in dB per decade (a path-loss exponent of 0.1; 6.65 CC1000 ADC counts): flatter, a few dB
of shadowing are factors of 10**k in distance, and the distances overflow."""
CHANNEL_MAX = 255
"""The largest channel label (a round's channels are 1..255)."""
LEVEL_MAX = 1e5
"""|c|, the reading at 1/b metres."""
SCALE_MAX = 1e6
"""b, 1/m."""
SPREAD_MAX = 1000.0
"""sigma_db."""
OFFSET_MAX = 1000.0
"""|tx_offset_db|."""
NODE_ID_MAX = 65534
"""The largest sensor id (0 and 0xFFFF are the protocol's relay and broadcast addresses)."""

_UNITS = ("dbm", "adc")


def _slope_problem(a: float, unit: Unit) -> str | None:
    if a == 0.0:
        return "a = 0 means RSSI does not depend on distance"
    # In dBm the reading falls as the signal weakens with distance; the CC1000's ADC reading rises.
    falls = unit == "dbm"
    if (a > 0.0) if falls else (a < 0.0):
        return (
            f"must be {'negative' if falls else 'positive'} in {unit}: the reading "
            f"{'falls' if falls else 'rises'} as the signal weakens with distance (a = {a:g} says the opposite)"
        )
    if abs(a) > SLOPE_MAX:
        return f"must be within +-{SLOPE_MAX:g}, not {a:g}"
    least = SLOPE_MIN_DB * abs(units_per_db(unit))
    if abs(a) < least:
        return (
            f"a = {a:g} is too flat: at least {least:.3g} {unit} per decade of distance"
            f" ({SLOPE_MIN_DB:g} dB, a path-loss exponent of 0.1), else the distances overflow"
        )
    return None


def calibration_problems(cal: Calibration) -> list[tuple[str, str]]:
    """Why ``cal`` cannot be used, as (field, problem) pairs; empty when it can. The one check of
    a calibration: ``snapd calibrate``'s fit, ``--calibration``, ``[estimator] calibration``, a
    scenario's, the stored one and ``PUT /api/v1/calibration`` all pass through it."""
    out: list[tuple[str, str]] = []

    def check(field: str, value: float, problem: str | None) -> None:
        if not math.isfinite(value):
            out.append((field, f"must be a finite number, not {value!r}"))
        elif problem is not None:
            out.append((field, problem))

    def positive(value: float, most: float) -> str | None:
        return None if 0.0 < value <= most else f"must be positive and at most {most:g}, not {value:g}"

    def within(value: float, most: float) -> str | None:
        return None if abs(value) <= most else f"must be within +-{most:g}, not {value:g}"

    if cal.unit not in _UNITS:
        return [("calibration.unit", f"{cal.unit!r} is not one of dbm, adc")]
    check("calibration.a", cal.a, _slope_problem(cal.a, cal.unit) if math.isfinite(cal.a) else None)
    check("calibration.b", cal.b, positive(cal.b, SCALE_MAX))
    check("calibration.c", cal.c, within(cal.c, LEVEL_MAX))
    check("calibration.sigma_db", cal.sigma_db, positive(cal.sigma_db, SPREAD_MAX))
    for node_id, n in sorted(cal.nodes.items()):
        prefix = f"calibration.nodes.{node_id}"
        if not 1 <= node_id <= NODE_ID_MAX:
            out.append(("calibration.nodes", f"sensor id {node_id} is outside 1..{NODE_ID_MAX}"))
            continue
        if n.a is not None:
            check(f"{prefix}.a", n.a, _slope_problem(n.a, cal.unit) if math.isfinite(n.a) else None)
        if n.b is not None:
            check(f"{prefix}.b", n.b, positive(n.b, SCALE_MAX))
        if n.c is not None:
            check(f"{prefix}.c", n.c, within(n.c, LEVEL_MAX))
        check(f"{prefix}.tx_offset_db", n.tx_offset_db, within(n.tx_offset_db, OFFSET_MAX))
    for label, ch in sorted(cal.channels.items()):
        if not 1 <= label <= CHANNEL_MAX:
            out.append(
                (
                    f"calibration.channels.{label}",
                    f"{label} is not a channel label (labels are 1..{CHANNEL_MAX})",
                )
            )
            continue
        check(f"calibration.channels.{label}.c", ch.c, within(ch.c, LEVEL_MAX))
    return out


def check_calibration(cal: Calibration, source: str = "calibration") -> Calibration:
    """``cal`` if usable, else InputFileError naming ``source``, the first bad field and why."""
    problems = calibration_problems(cal)
    if problems:
        field, problem = problems[0]
        raise InputFileError(source, problem, field=field)
    return cal


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The ``[calibration]`` table as plain values (the JSON of ``GET /api/v1/calibration``)."""
    out: dict[str, Any] = {"unit": cal.unit, "a": cal.a, "b": cal.b, "c": cal.c, "sigma_db": cal.sigma_db}
    if cal.nodes:
        nodes: dict[str, dict[str, float]] = {}
        for node_id, n in sorted(cal.nodes.items()):
            entry = {k: v for k, v in (("a", n.a), ("b", n.b), ("c", n.c)) if v is not None}
            if n.tx_offset_db:
                entry["tx_offset_db"] = n.tx_offset_db
            nodes[str(node_id)] = entry
        out["nodes"] = nodes
    if cal.channels:
        out["channels"] = {str(label): {"c": ch.c} for label, ch in sorted(cal.channels.items())}
    return out


def parse_calibration_toml(text: str, source: str) -> Calibration:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise InputFileError(source, f"not valid TOML: {err}") from None
    table = doc.get("calibration")
    if not isinstance(table, Mapping):
        raise InputFileError(source, "no [calibration] table", field="calibration")
    return calibration_from_dict(table, source)


def read_calibration_toml(path: str | Path) -> Calibration:
    return parse_calibration_toml(read_text(path), str(path))


def calibration_to_toml(cal: Calibration, comment: str | None = None) -> str:
    lines: list[str] = []
    if comment:
        lines += [f"# {line}" for line in comment.splitlines()]
    d = calibration_to_dict(cal)
    lines += [
        "[calibration]",
        f'unit = "{d["unit"]}"',
        f"a = {d['a']!r}",
        f"b = {d['b']!r}",
        f"c = {d['c']!r}",
        f"sigma_db = {d['sigma_db']!r}",
    ]
    for node_id, entry in d.get("nodes", {}).items():
        lines.append("")
        lines.append(f"[calibration.nodes.{node_id}]")
        lines += [f"{k} = {v!r}" for k, v in entry.items()]
    for label, entry in d.get("channels", {}).items():
        lines.append("")
        lines.append(f"[calibration.channels.{label}]")
        lines += [f"{k} = {v!r}" for k, v in entry.items()]
    return "\n".join(lines) + "\n"


def write_calibration_toml(path: str | Path, cal: Calibration, comment: str | None = None) -> None:
    Path(path).write_text(calibration_to_toml(cal, comment), encoding="utf-8")


def default_model_note(hint: str) -> str:
    """What falling back to the default model means, in one line for a person (``snapd locate``
    on stderr, ``snapd run`` in its log at every round); ``hint`` says how to give a calibration."""
    d = Calibration()
    return (
        f"no calibration given: the default model is used (dBm, a = {d.a:g}, c = {d.c:g} at 1 m,"
        f" sigma {d.sigma_db:g} dB), not one measured where these sensors are; distances, and so"
        f" the positions' scale, can be wrong by a factor of several: {hint}"
    )
