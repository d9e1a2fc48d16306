"""The calibration TOML (and its JSON twin on the API): the RSSI-to-distance model of eq. 1."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from snapd.errors import InputFileError
from snapd.estimator import Calibration, NodeCalibration, Unit
from snapd.formats.cells import read_text
from snapd.formats.measurements import RSSI_KINDS

_CAL_KEYS = {"unit", "a", "b", "c", "sigma_db", "nodes"}
_NODE_KEYS = {"a", "b", "c", "tx_offset_db"}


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
    if a == 0.0:
        raise InputFileError(source, "a = 0 means RSSI does not depend on distance", field="calibration.a")
    b = _number(source, "calibration.b", data.get("b", 1.0))
    if b <= 0.0:
        raise InputFileError(source, f"b must be positive, not {b}", field="calibration.b")
    c = _number(source, "calibration.c", data.get("c", -37.7))
    sigma = _number(source, "calibration.sigma_db", data.get("sigma_db", 3.9))
    if sigma <= 0.0:
        raise InputFileError(source, f"sigma_db must be positive, not {sigma}", field="calibration.sigma_db")
    nodes: dict[int, NodeCalibration] = {}
    raw_nodes = data.get("nodes", {})
    if not isinstance(raw_nodes, Mapping):
        raise InputFileError(source, "must be a table of sensor ids", field="calibration.nodes")
    for key, entry in raw_nodes.items():
        try:
            node_id = int(key)
        except (TypeError, ValueError):
            raise InputFileError(source, f"{key!r} is not a sensor id", field="calibration.nodes") from None
        if node_id < 1:
            raise InputFileError(source, f"sensor id {node_id} is below 1", field="calibration.nodes")
        prefix = f"calibration.nodes.{node_id}"
        if not isinstance(entry, Mapping):
            raise InputFileError(source, "must be a table", field=prefix)
        bad = set(entry) - _NODE_KEYS
        if bad:
            raise InputFileError(source, f"unknown key(s) {', '.join(sorted(bad))}", field=prefix)
        vals = {k: _number(source, f"{prefix}.{k}", v) for k, v in entry.items()}
        if vals.get("a") == 0.0:
            raise InputFileError(source, "a = 0 means RSSI does not depend on distance", field=f"{prefix}.a")
        if "b" in vals and vals["b"] <= 0.0:
            raise InputFileError(source, "b must be positive", field=f"{prefix}.b")
        nodes[node_id] = NodeCalibration(
            a=vals.get("a"), b=vals.get("b"), c=vals.get("c"), tx_offset_db=vals.get("tx_offset_db", 0.0)
        )
    unit_value: Unit = "adc" if unit == "adc" else "dbm"
    return Calibration(unit=unit_value, a=a, b=b, c=c, sigma_db=sigma, nodes=nodes)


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
