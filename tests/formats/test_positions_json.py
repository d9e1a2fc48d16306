"""The positions JSON has one writer: what the estimator computed reaches it, the API's schema
describes exactly what it writes, and the store reads back what it wrote."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest

from snapd.domain import (
    CalibrationOrigin,
    CalibrationSource,
    Ellipse,
    MirrorPlace,
    NodeOffsets,
    NodePosition,
    Positions,
)
from snapd.estimator import Calibration, LocateOptions, locate, uncertainty
from snapd.estimator.synthetic import random_layout, simulate
from snapd.formats import (
    flag_reason,
    from_estimate,
    positions_from_json,
    positions_to_dict,
    positions_to_json,
)
from snapd.http import schemas as s

CAL = Calibration(a=-25.0, c=-40.0, sigma_db=2.0)
HANDED = CalibrationOrigin(CalibrationSource.HANDED, "cal.toml")


def _biased_network() -> Positions:
    """Eight sensors, sensor 5 transmitting 8 dB hot, directions kept separate, offsets on."""
    rng = np.random.default_rng(11)
    truth = random_layout(8, 12.0, rng)
    hot = np.zeros(8)
    hot[4] = 8.0
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng, samples=5, tx_offset_db=hot)
    result = locate(meas, CAL, options=LocateOptions(bidirectional="separate", offsets="on"))
    return from_estimate(result, stage="final", calibration=CAL, origin=HANDED, round_id=7)


def _mirrored_network() -> tuple[Positions, np.ndarray]:
    """Six sensors, sensor 3 close to the line through sensors 1 and 2: the relative frame's
    reflection (fixed by sensor 3's side) is uncertain. Returns the served positions and the truth
    in the relative frame."""
    cal = Calibration(a=-25.0, c=-40.0, sigma_db=4.0)
    rng = np.random.default_rng(3)
    truth = random_layout(6, 8.0, rng)
    truth[2] = truth[0] + 0.6 * (truth[1] - truth[0]) + np.array([0.0, 0.3])
    meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng, samples=3)
    result = locate(meas, cal)
    return from_estimate(result, stage="final", calibration=cal, origin=HANDED), truth


def test_a_reflection_the_data_do_not_fix_is_served_as_two_places() -> None:
    served, _ = _mirrored_network()
    doc = positions_to_dict(served)
    p = doc["reflection_p"]
    assert 0.05 < p <= 0.5
    by_id = {n["id"]: n for n in doc["nodes"]}
    # Sensors 1 and 2 define the x axis: their mirror image is themselves, one place.
    assert "mirror" not in by_id[1]
    assert "mirror" not in by_id[2]
    for node_id in (3, 4, 5, 6):
        node = by_id[node_id]
        m = node["mirror"]
        assert (m["x"], m["y"], m["p"]) == (node["x"], -node["y"], p)
        (xx, xy), (yx, yy) = node["cov"]
        assert m["cov"] == [[xx, -xy], [-yx, yy]]
        assert (m["ellipse"]["major_m"], m["ellipse"]["minor_m"]) == pytest.approx(
            (node["ellipse"]["major_m"], node["ellipse"]["minor_m"])
        )
        # Two places, each fixed by the data: flagged and told why with p; still localizable
        # unless it could also be mirrored across its own neighbours (then both are said).
        assert "flip_ambiguous" in node["flags"]
        why = node["flag_reasons"]["flip_ambiguous"]
        assert f"p = {p:.2f}" in why
        assert "mirror image of the whole layout" in why
        assert node["localizable"] is ("across its neighbours" not in why)
    assert [by_id[k]["localizable"] for k in (4, 5, 6)] == [True, True, True]
    # Each ellipse is the node's own covariance's, not one widened to hold the mirror image too:
    # some mirror places lie outside their node's ellipse (a widened one would hold every one).
    outside = 0
    for node in served.nodes:
        if node.mirror is None or node.ellipse is None:
            continue
        major, minor, _ = uncertainty.ellipse(np.array(node.cov))
        assert (node.ellipse.major_m, node.ellipse.minor_m) == pytest.approx((major, minor))
        error = np.array([node.mirror.x - node.x, node.mirror.y - node.y])
        outside += not uncertainty.inside_ellipse(error, np.array(node.cov))
    assert outside >= 2
    assert s.PositionsOut.model_validate(doc).nodes[2].mirror is not None


def test_the_two_places_read_back_from_the_store() -> None:
    served, _ = _mirrored_network()
    back = positions_from_json(positions_to_json(served))
    assert back == served
    assert back.nodes[3].mirror is not None


def test_what_the_estimator_computed_is_served() -> None:
    served = _biased_network()
    doc = positions_to_dict(served)
    assert (doc["round"], doc["stage"], doc["scale_known"]) == (7, "final", True)
    assert 0.0 <= doc["reflection_p"] <= 1.0
    assert doc["info"]["solver"] == "ml"
    assert doc["calibration"] == {
        "unit": "dbm",
        "a": -25.0,
        "b": 1.0,
        "c": -40.0,
        "sigma_db": 2.0,
        "source": "handed",
        "name": "cal.toml",
    }
    for node in doc["nodes"]:
        assert node["crb_m"] > 0.0
        assert node["links"] == 7
        assert node["residual_rms"] >= 0.0
        assert set(node["offsets"]) == {
            "total_db",
            "total_std_db",
            "tx_db",
            "rx_db",
            "tx_std_db",
            "rx_std_db",
        }
        assert node["offset_db"] == node["offsets"]["total_db"]
        assert (node["tx_offset_db"], node["rx_offset_db"]) == (
            node["offsets"]["tx_db"],
            node["offsets"]["rx_db"],
        )
        assert set(node["flag_reasons"]) == set(node["flags"])
        assert set(node["ellipse"]) == {"major_m", "minor_m", "angle_deg"}
    hot = next(n for n in doc["nodes"] if n["id"] == 5)
    assert "biased" in hot["flags"]
    assert hot["offsets"]["tx_db"] > 5.0
    # Each offset with its std (conditional on the positions: a lower bound), the reason with it.
    stds = [hot["offsets"][k] for k in ("total_std_db", "tx_std_db", "rx_std_db")]
    assert all(0.0 < v < 5.0 for v in stds), stds
    assert abs(hot["offsets"]["tx_db"] - 8.0) < 4.0 * hot["offsets"]["tx_std_db"] + 2.0
    assert f"(std {hot['offsets']['tx_std_db']:.1f} dB)" in hot["flag_reasons"]["biased"]
    assert "transmits +" in hot["flag_reasons"]["biased"]


def test_the_schema_describes_exactly_what_is_written() -> None:
    doc = positions_to_dict(_biased_network())
    mirrored = positions_to_dict(_mirrored_network()[0])
    # Every key written is in the schema, and the schema has no key the writer never writes.
    assert set(doc) == set(s.PositionsOut.model_fields)
    node_keys = set().union(*(set(n) for n in doc["nodes"] + mirrored["nodes"]))
    assert node_keys == set(s.NodePositionOut.model_fields)
    assert set(doc["nodes"][0]["offsets"]) == set(s.OffsetsOut.model_fields)
    assert set(doc["nodes"][0]["ellipse"]) == set(s.EllipseOut.model_fields)
    assert set(mirrored["nodes"][2]["mirror"]) == set(s.MirrorOut.model_fields)
    assert (
        s.PositionsOut.model_validate(mirrored).model_dump(exclude_unset=True)["nodes"][2]["mirror"]["p"] > 0
    )
    # And it validates (types, not only names).
    assert s.PositionsOut.model_validate(doc).model_dump(exclude_unset=True)["nodes"][0]["id"] == 1


def test_the_store_reads_back_what_the_writer_wrote() -> None:
    served = _biased_network()
    back = positions_from_json(positions_to_json(served))
    assert positions_to_dict(back) == positions_to_dict(served)
    assert back.nodes == served.nodes


def test_an_older_stored_copy_reads_with_defaults() -> None:
    old = (
        '{"frame":"relative","stage":"final","round":3,"updated_at":"2026-12-12T08:00:00Z",'
        '"nodes":[{"id":1,"x":0.0,"y":0.0,"cov":[[0,0],[0,0]],"localizable":true,"flags":[]}]}'
    )
    back = positions_from_json(old)
    assert (back.scale_known, back.reflection_p, dict(back.info)) == (True, None, {})
    assert back.nodes == (NodePosition(id=1, x=0.0, y=0.0),)
    assert back.updated_at == datetime(2026, 12, 12, 8, tzinfo=UTC)


def test_optional_keys_appear_only_when_known() -> None:
    bare = Positions(nodes=(NodePosition(id=1, x=0.0, y=0.0),), stage="streaming")
    doc = positions_to_dict(bare)
    assert "reflection_p" not in doc
    assert set(doc["nodes"][0]) == {"id", "x", "y", "cov", "localizable", "flags", "flag_reasons"}
    pooled = NodePosition(id=2, x=1.0, y=0.0, offsets=NodeOffsets(total_db=3.0, total_std_db=0.5))
    node = positions_to_dict(Positions(nodes=(pooled,)))["nodes"][0]
    assert node["offset_db"] == 3.0
    assert "tx_offset_db" not in node
    assert node["offsets"]["tx_db"] is None


def test_a_non_finite_position_is_refused_and_non_finite_info_is_null() -> None:
    with pytest.raises(ValueError, match="sensor 4: positions must be finite"):
        positions_to_dict(Positions(nodes=(NodePosition(id=4, x=float("nan"), y=0.0),)))
    doc = positions_to_dict(Positions(info={"cost": float("inf"), "tried": [{"cost": float("nan")}]}))
    assert doc["info"] == {"cost": None, "tried": [{"cost": None}]}


@pytest.mark.parametrize(
    ("flag", "node", "words"),
    [
        ("too_few_links", NodePosition(id=1, x=0, y=0, links=2), "2 neighbours measured"),
        ("too_few_links", NodePosition(id=1, x=0, y=0, links=1), "1 neighbour measured"),
        ("outlier", NodePosition(id=1, x=0, y=0, residual_rms=3.14), "residual RMS 3.1 sigma"),
        (
            "biased",
            NodePosition(id=1, x=0, y=0, offsets=NodeOffsets(total_db=-6.04, total_std_db=1.25)),
            "read -6.0 dB off the calibration (std 1.2 dB)",
        ),
        ("flip_ambiguous", NodePosition(id=1, x=0, y=0), "mirror image"),
        (
            "flip_ambiguous",
            NodePosition(id=3, x=2, y=1.5, mirror=MirrorPlace(2.0, -1.5, ((1.0, 0.0), (0.0, 1.0)), 0.234)),
            "p = 0.23 that it is at (2.00, -1.50) m instead",
        ),
        ("something_new", NodePosition(id=1, x=0, y=0), "flagged something new"),
    ],
)
def test_each_flag_says_why(flag: str, node: NodePosition, words: str) -> None:
    assert words in flag_reason(flag, node)


def test_an_ellipse_and_offsets_survive_the_round_trip() -> None:
    node = NodePosition(
        id=3,
        x=1.5,
        y=2.5,
        cov=((0.1, 0.0), (0.0, 0.2)),
        flags=("biased",),
        reasons=(("biased", "why"),),
        links=4,
        ellipse=Ellipse(1.0, 0.5, 30.0),
        crb_m=0.4,
        offsets=NodeOffsets(6.0, 1.0, 5.0, 1.0, 0.8, 0.9),
        residual_rms=1.1,
        mirror=MirrorPlace(1.5, -2.5, ((0.1, -0.0), (-0.0, 0.2)), 0.2, Ellipse(1.0, 0.5, -30.0)),
    )
    positions = Positions(nodes=(node,), frame="relative", stage="final", reflection_p=0.2, scale_known=False)
    assert positions_from_json(positions_to_json(positions)) == positions


def test_the_scale_is_unknown_only_with_the_default_calibration_and_no_anchors() -> None:
    rng = np.random.default_rng(4)
    truth = random_layout(6, 10.0, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    relative = locate(meas, CAL)
    anchors = {k + 1: (float(x), float(y)) for k, (x, y) in enumerate(truth[:3])}
    absolute = locate(meas, CAL, anchors=anchors)
    default = CalibrationOrigin(CalibrationSource.DEFAULT)
    assert not from_estimate(relative, stage="final", calibration=CAL, origin=default).scale_known
    assert from_estimate(absolute, stage="final", calibration=CAL, origin=default).scale_known
    for source in (CalibrationSource.HANDED, CalibrationSource.STORED, CalibrationSource.SCENARIO):
        served = from_estimate(relative, stage="final", calibration=CAL, origin=CalibrationOrigin(source))
        assert served.scale_known
        back = positions_from_json(positions_to_json(served))
        assert back.calibration_origin == CalibrationOrigin(source)
        assert back.calibration == served.calibration
