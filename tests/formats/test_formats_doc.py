"""docs/formats.md's examples are files snapd reads as the page says: each block is fed to the
reader of its format (and the positions JSON to the API's own model)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from snapd.formats import (
    parse_calibration_toml,
    positions_from_dict,
    positions_to_dict,
    read_measurements_csv,
    read_positions_csv,
)
from snapd.http.schemas import PositionsOut
from snapd.wire.capture import Chunk, Event, read_capture, replay

DOC = Path(__file__).resolve().parents[2] / "docs" / "formats.md"
BLOCK = re.compile(r"```(?P<kind>csv|json|toml)\n(?P<body>.*?)```", re.S)
BLOCKS = [(m.group("kind"), m.group("body")) for m in BLOCK.finditer(DOC.read_text(encoding="utf-8"))]


def test_the_page_has_its_five_examples() -> None:
    assert [kind for kind, _ in BLOCKS] == ["csv", "csv", "json", "toml", "json"]


def test_the_measurements_example(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text(BLOCKS[0][1], encoding="utf-8")
    samples = read_measurements_csv(path)
    assert [(s.tx, s.rx, s.rssi, s.kind, s.battery_mv) for s in samples] == [
        (2, 1, -61.0, "dbm", 3000),
        (1, 2, -64.0, "dbm", 2950),
    ]


def test_the_positions_csv_example(tmp_path: Path) -> None:
    path = tmp_path / "p.csv"
    path.write_text(BLOCKS[1][1], encoding="utf-8")
    assert read_positions_csv(path) == {1: (0.0, 0.0), 2: (6.0, 0.0), 3: (0.0, 7.0)}


def test_the_positions_json_example_is_what_the_api_serves() -> None:
    doc = json.loads(BLOCKS[2][1])
    served = PositionsOut.model_validate({**doc, "round": None, "updated_at": None})
    assert [n.id for n in served.nodes] == [1, 2, 3]
    assert served.nodes[0].cov == [[0.0, 0.0], [0.0, 0.0]]
    # The one writer, given what the example says, writes the example again, key for key.
    again = positions_to_dict(positions_from_dict(doc))
    assert {**again, "updated_at": None} == {**doc, "updated_at": None}
    # A sensor with two places: its mirror image across the x axis, with the frame's reflection_p.
    third = doc["nodes"][2]
    assert third["mirror"]["p"] == doc["reflection_p"]
    assert (third["mirror"]["x"], third["mirror"]["y"]) == (third["x"], -third["y"])
    assert f"p = {doc['reflection_p']:.2f}" in third["flag_reasons"]["flip_ambiguous"]


def test_the_calibration_example() -> None:
    cal = parse_calibration_toml(BLOCKS[3][1], "docs/formats.md")
    assert (cal.unit, cal.a, cal.b, cal.c, cal.sigma_db) == ("dbm", -23.0, 1.0, -37.7, 3.9)
    assert cal.nodes[5].c == -41.0
    assert cal.nodes[5].tx_offset_db == 6.0
    assert cal.channel_offset(26) == pytest.approx(-1.5)


def test_the_capture_example(tmp_path: Path) -> None:
    path = tmp_path / "c.jsonl"
    path.write_text(BLOCKS[4][1], encoding="utf-8")
    records = list(read_capture(path))
    assert [type(r) for r in records] == [Chunk, Chunk, Event, Event]
    assert records[1] == Chunk(1766221800.200001, "tx", bytes.fromhex("7e442400ffff00000222640000d5ea7e"))
    replayed = replay(path)
    # An ACTIVE_DONE from sensor 2 and snapd's SET_PASSIVE(0) broadcast (docs/protocol.md's vectors).
    assert [f.direction for f in replayed.decoded] == ["rx", "tx"]
    assert replayed.errors == []
    assert replayed.events[0].reason == "read failed: device disconnected"
