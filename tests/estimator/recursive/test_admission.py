"""Admission of streamed sensors: alone after three links to localized ones, or in a group the
localized sensors fix only together; never on one or two links; by the end of a round in the
daemon's order, every sensor the batch solve fixes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from benchmarks.synthetic import make_network, reports
from snapd.domain import Sample
from snapd.estimator import Calibration, RecursiveEstimator, RecursiveOptions, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.recursive.admission import fixed_groups, fixed_nodes
from tests.timeouts import scaled

CAL = Calibration(unit="dbm", a=-23.0, b=1.0, c=-37.7, sigma_db=1.0)
# Six sensors linked all to all (the localized body), and the sensors that join them.
BODY = {1: (0.0, 0.0), 2: (10.0, 0.0), 3: (5.0, 8.0), 4: (14.0, 9.0), 5: (2.0, 12.0), 6: (9.0, 15.0)}
JOINING = {7: (21.0, 2.0), 8: (22.0, 12.0), 9: (-9.0, 6.0), 10: (7.0, -9.0), 11: (15.0, 24.0)}
TRUTH = {**BODY, **JOINING}


def _exchange(u: int, v: int, rng: np.random.Generator) -> list[Sample]:
    """Both directions of one exchange, at eq. 1 plus 0.3 dB of noise."""
    d = math.dist(TRUTH[u], TRUTH[v])
    mean = CAL.c + CAL.a * math.log10(d)
    return [
        Sample(tx=u, rx=v, rssi=mean + float(rng.normal(0.0, 0.3)), seq=0, round=1),
        Sample(tx=v, rx=u, rssi=mean + float(rng.normal(0.0, 0.3)), seq=0, round=1),
    ]


def _body_estimator(rng: np.random.Generator) -> RecursiveEstimator:
    est = RecursiveEstimator(CAL)
    for u in BODY:
        for v in BODY:
            if u < v:
                est.update(_exchange(u, v, rng))
    assert set(est.index) == set(BODY)
    return est


def test_two_sensors_that_fix_each_other_are_admitted_together() -> None:
    # 7 and 8 have two links each into the body and one between them (five distances, four
    # unknowns): neither can be multilaterated alone; together they are rigid. The link between
    # them arrives first, before either is localized.
    rng = np.random.default_rng(1)
    est = _body_estimator(rng)
    for u, v in ((7, 8), (7, 2), (7, 4)):
        est.update(_exchange(u, v, rng))
    nodes = est.positions().by_id()
    assert "too_few_links" in nodes[7].flags
    assert "too_few_links" in nodes[8].flags
    for u, v in ((8, 4), (8, 6)):
        est.update(_exchange(u, v, rng))
    p = est.positions()
    nodes = p.by_id()
    assert nodes[7].localizable
    assert nodes[8].localizable
    ids = sorted(set(BODY) | {7, 8})
    xy = np.array([(nodes[i].x, nodes[i].y) for i in ids])
    assert aligned_rmse(xy, np.array([TRUTH[i] for i in ids])) < 0.5


def test_a_sensor_with_links_to_one_or_two_localized_sensors_is_not_admitted() -> None:
    rng = np.random.default_rng(2)
    est = _body_estimator(rng)
    est.update(_exchange(9, 1, rng))  # one link: no place at all
    est.update(_exchange(10, 1, rng) + _exchange(10, 2, rng))  # two: a place and its mirror image
    # 11 has one link into the body and one to 10: with 10, four distances for four unknowns, and
    # each of them a mirror image (two sensors with two links each and one between them would do).
    est.update(_exchange(11, 6, rng) + _exchange(11, 10, rng))
    nodes = est.positions().by_id()
    for node_id in (9, 10, 11):
        assert not nodes[node_id].localizable
        assert nodes[node_id].flags == ("too_few_links",)
    assert set(est.index) == set(BODY)
    est.update(_exchange(10, 3, rng))  # a third link: 10 alone; 11 still has two
    assert set(est.index) == set(BODY) | {10}
    est.update(_exchange(11, 4, rng))
    assert set(est.index) == set(BODY) | {10, 11}


def test_rigidity_not_a_count_decides_a_group() -> None:
    # A rigid quadrilateral (all six links) hanging on two links to the body: every sensor has three
    # links, but the group can still turn about the body. A third link to the body holds it.
    square = [21, 22, 23, 24]
    links = {u: {v for v in square if v != u} for u in square}
    links[21] |= {1}
    links[22] |= {2}
    links.update({1: {21}, 2: {22}, 3: set()})

    def neighbours(u: int) -> set[int]:
        return links.get(u, set())

    body = {1, 2, 3}
    assert fixed_nodes(square, body, neighbours) == []
    assert fixed_groups(square, body, neighbours) == []
    links[23] |= {3}
    links[3] = {23}
    assert fixed_nodes(square, body, neighbours) == square
    assert fixed_groups(square, body, neighbours) == [square]
    assert fixed_groups(square, body, neighbours, min_ring=4) == []
    # Cut to three candidates (those nearest the body): the triangle they make is held already.
    assert fixed_groups(square, body, neighbours, limit=3) == [[21, 22, 23]]


@pytest.mark.timeout(scaled(120))
def test_every_sensor_the_batch_fixes_is_localized_live_by_the_end_of_a_round() -> None:
    # The daemon's order: one sensor active at a time polling all its neighbours, three exchanges to a
    # report. Admission in the paper's trilateration order alone stalls here at 14 of 50 sensors.
    net = make_network(50, degree=10.0, seed=4)
    stream = list(reports(net))
    est = RecursiveEstimator(net.calibration)
    for report in stream:
        est.update(report)
    live = {n.id: (n.x, n.y) for n in est.positions().nodes if n.localizable}
    batch = locate([s for r in stream for s in r], net.calibration)
    fixed = {n.id for n in batch.nodes if n.localizable}
    # A sensor the batch places on two links (and its mirror test) waits live for a third link.
    held = {u for u in fixed if len(est.book.neighbours(u) & fixed) >= 3}
    assert len(held) >= 40
    assert held <= set(live)
    assert len(live) >= len(fixed)
    ids = sorted(live)
    rmse = aligned_rmse(np.array([live[i] for i in ids]), np.array([net.positions[i] for i in ids]))
    assert rmse < 15.0  # the batch: 7.9 m over its 41 sensors, sigma / n_p 1.7 at degree 8
    alone = RecursiveEstimator(net.calibration, options=RecursiveOptions(groups=False))
    for report in stream:
        alone.update(report)
    assert len(alone.index) < 20
