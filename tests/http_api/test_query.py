"""SNAP queries: answers and uncertainties, checked against seeded Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from snapd.domain import NodePosition, Positions
from snapd.http import query

COV = ((0.5, 0.3), (0.3, 0.4))  # correlated: the 2-D integral must not treat x and y apart


def _positions() -> Positions:
    return Positions(
        nodes=(
            NodePosition(1, 0.0, 0.0),  # the relative frame's origin: zero covariance
            NodePosition(2, 4.0, 0.0, cov=((0.2, 0.0), (0.0, 0.0))),  # on the x axis: y fixed
            NodePosition(3, 1.0, 3.0, cov=COV),
            NodePosition(4, 6.0, 5.0, cov=((1.0, -0.2), (-0.2, 2.0))),
            NodePosition(
                5, 1.2, 0.2, cov=((9.0, 0.0), (0.0, 9.0)), localizable=False, flags=("too_few_links",)
            ),
        ),
        stage="final",
    )


def _monte_carlo(node: NodePosition, inside: object, n: int = 200_000) -> float:
    rng = np.random.default_rng(7)
    pts = rng.multivariate_normal([node.x, node.y], np.array(node.cov), size=n)
    return float(np.mean(inside(pts[:, 0], pts[:, 1])))  # type: ignore[operator]


def test_nearest_skips_sensors_that_are_not_localizable() -> None:
    answer = query.nearest(_positions(), 1.3, 0.3)
    assert [h.id for h in answer.hits] == [1]
    assert answer.excluded == (5,)
    assert answer.hits[0].distance == pytest.approx(math.hypot(1.3, 0.3))
    assert answer.hits[0].distance_sd == 0.0  # sensor 1 is fixed in this frame


def test_nearest_of_nothing() -> None:
    assert query.nearest(Positions(), 0.0, 0.0) == query.Answer((), ())


def test_within_probability_matches_monte_carlo() -> None:
    x, y, r = 1.5, 2.5, 1.2
    answer = query.within(_positions(), x, y, r)
    assert [h.id for h in answer.hits] == [3]
    node = _positions().nodes[2]
    expected = _monte_carlo(node, lambda xs, ys: (xs - x) ** 2 + (ys - y) ** 2 <= r * r)
    assert answer.hits[0].p_inside == pytest.approx(expected, abs=0.005)


def test_region_probability_matches_monte_carlo_and_handles_degenerate_covariances() -> None:
    answer = query.region(_positions(), -0.5, -0.5, 4.2, 3.5)
    assert [h.id for h in answer.hits] == [1, 2, 3]
    p = {h.id: h.p_inside for h in answer.hits}
    assert p[1] == 1.0
    node2 = _positions().nodes[1]
    assert p[2] == pytest.approx(_monte_carlo(node2, lambda xs, ys: (xs <= 4.2) & (xs >= -0.5)), abs=0.005)
    node3 = _positions().nodes[2]
    expected3 = _monte_carlo(node3, lambda xs, ys: (xs >= -0.5) & (xs <= 4.2) & (ys >= -0.5) & (ys <= 3.5))
    assert p[3] == pytest.approx(expected3, abs=0.005)


def test_distance_sd_matches_monte_carlo_of_independent_estimates() -> None:
    pos = _positions()
    d = query.distance(pos, 3, 4)
    assert d.distance == pytest.approx(math.hypot(5.0, 2.0))
    rng = np.random.default_rng(11)
    a = rng.multivariate_normal([1.0, 3.0], np.array(COV), size=200_000)
    b = rng.multivariate_normal([6.0, 5.0], np.array([[1.0, -0.2], [-0.2, 2.0]]), size=200_000)
    spread = float(np.std(np.hypot(*(b - a).T)))
    assert d.distance_sd == pytest.approx(spread, rel=0.03)


def test_distance_to_self_and_errors() -> None:
    pos = _positions()
    assert query.distance(pos, 4, 4) == query.Distance(4, 4, 0.0, 0.0)
    # Two estimates on top of each other: the sd is the largest spread of their difference.
    stacked = Positions(nodes=(NodePosition(6, 1.0, 1.0, cov=COV), NodePosition(7, 1.0, 1.0, cov=COV)))
    expected = math.sqrt(max(np.linalg.eigvalsh(2 * np.array(COV))))
    assert query.distance(stacked, 6, 7).distance_sd == pytest.approx(expected)
    with pytest.raises(query.UnknownSensor, match="sensor 9 has no position"):
        query.distance(pos, 1, 9)
    with pytest.raises(query.UnknownSensor, match="sensor 5 is not localizable \\(too_few_links\\)"):
        query.distance(pos, 5, 1)


_COORD = st.floats(-1e6, 1e6)
_VAR = st.one_of(st.just(0.0), st.floats(1e-300, 1e-200), st.floats(1e-6, 1e6), st.floats(1e200, 1e300))


@st.composite
def _node(draw: st.DrawFn, node_id: int) -> NodePosition:
    sxx, syy = draw(_VAR), draw(_VAR)
    rho = draw(st.floats(-1.0, 1.0))
    sxy = rho * math.sqrt(sxx) * math.sqrt(syy)
    return NodePosition(node_id, draw(_COORD), draw(_COORD), cov=((sxx, sxy), (sxy, syy)))


@settings(max_examples=100)
@given(
    nodes=st.lists(st.integers(1, 50), min_size=1, max_size=5, unique=True).flatmap(
        lambda ids: st.tuples(*(_node(i) for i in ids))
    ),
    x=_COORD,
    y=_COORD,
    r=st.floats(1e-300, 1e6),
    box=st.tuples(_COORD, _COORD, _COORD, _COORD),
)
def test_queries_stay_finite_and_probabilities_in_range(
    nodes: tuple[NodePosition, ...], x: float, y: float, r: float, box: tuple[float, float, float, float]
) -> None:
    """Whatever the covariances (zero, tiny, huge) and points in range: no warning, p in [0, 1]."""
    pos = Positions(nodes=nodes)
    xmin, xmax = sorted(box[:2])
    ymin, ymax = sorted(box[2:])
    hits = [
        *query.nearest(pos, x, y).hits,
        *query.within(pos, x, y, r).hits,
        *query.region(pos, xmin, ymin, xmax, ymax).hits,
    ]
    for hit in hits:
        assert math.isfinite(hit.distance)
        assert hit.distance_sd >= 0.0
        if hit.p_inside is not None:
            assert 0.0 <= hit.p_inside <= 1.0
    d = query.distance(pos, nodes[0].id, nodes[-1].id)
    assert d.distance >= 0.0
    assert d.distance_sd >= 0.0
