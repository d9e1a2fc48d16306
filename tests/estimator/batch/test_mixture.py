"""The posterior mean over near-equal optima (``batch.mixture``, ``LocateOptions.optima``): two
equal lows give their midpoint, a mirror image is one optimum, a dominant low is the best solve
itself, and the option through ``locate``."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from snapd.estimator import Calibration, LocateOptions, locate
from snapd.estimator.batch import mixture, solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.model import Measurements, link_channel
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-30.0, c=-40.0, sigma_db=4.0)
# Three anchors on a line and a free sensor off it: its mirror image across the line has the same
# distances to every other sensor, so the same cost and curvature (two equal lows).
ON_LINE = np.array([[0.0, 0.0], [4.0, 0.0], [8.0, 0.0], [4.0, 3.0]])
ANCHORS = {1: (0.0, 0.0), 2: (4.0, 0.0), 3: (8.0, 0.0)}


def _on_line(seed: int = 3) -> Measurements:
    return simulate(ON_LINE, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=np.random.default_rng(seed))


def _problem(meas: Measurements, anchors: bool) -> solver.Problem:
    links = links_for(meas, "average")
    channel = link_channel(links, CAL, meas.node_ids)
    extra: dict[str, object] = {}
    if anchors:
        extra = {"anchor_idx": np.arange(3, dtype=np.intp), "anchor_xy": ON_LINE[:3].copy()}
    return solver.Problem(links, channel, solver.rss_sigma(links, CAL.sigma_db), **extra)  # type: ignore[arg-type]


def test_two_equal_lows_give_their_midpoint() -> None:
    p = _problem(_on_line(), anchors=True)
    best = solver.levenberg_marquardt(p, ON_LINE, max_iterations=200)
    mirror = best.positions.copy()
    mirror[3, 1] *= -1.0
    out = mixture.combine(p, best, [mirror], active=np.arange(4, dtype=np.intp))
    assert out.mixture is not None
    np.testing.assert_allclose(out.mixture.weights, [0.5, 0.5], atol=1e-3)
    np.testing.assert_allclose(out.result.positions[3], [best.positions[3, 0], 0.0], atol=1e-2)
    # The spread between the two: the node's y varies by its distance from the line, squared.
    spread = out.mixture.spread()
    assert math.isclose(spread[3, 1, 1], best.positions[3, 1] ** 2, rel_tol=1e-3)
    assert out.mixture.info()["count"] == 2


def test_a_dominant_low_is_the_best_solve_itself() -> None:
    p = _problem(_on_line(), anchors=True)
    best = solver.levenberg_marquardt(p, ON_LINE, max_iterations=200)
    worse = best.positions.copy()
    worse[3] = [4.0, 0.4]  # the line's own basin, far costlier than the two lows
    out = mixture.combine(p, best, [worse, best.positions.copy()], active=np.arange(4, dtype=np.intp))
    assert out.mixture is None
    assert out.result is best


def test_a_mirror_image_of_the_layout_is_the_same_optimum_anchor_free() -> None:
    rng = np.random.default_rng(5)
    truth = random_layout(8, 10.0, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    p = _problem(meas, anchors=False)
    best = solver.levenberg_marquardt(p, truth, max_iterations=200)
    mirrored = best.positions * np.array([-1.0, 1.0]) + 3.0  # a reflection and a shift: no new low
    out = mixture.combine(p, best, [mirrored], active=np.arange(8, dtype=np.intp))
    assert out.mixture is None
    assert out.result is best


def test_weights_are_laplace_masses() -> None:
    # exp(-cost) det(H)^(-1/2): a cost lower by log 2 doubles the mass, a log det higher by 2 log 2 halves it.
    w = mixture.weights(np.array([10.0, 10.0 - math.log(2.0)]), np.array([0.0, 2.0 * math.log(2.0)]))
    np.testing.assert_allclose(w, [0.5, 0.5])
    w = mixture.weights(np.array([10.0, 10.0 + math.log(3.0)]), np.zeros(2))
    np.testing.assert_allclose(w, [0.75, 0.25])


def test_locate_averages_a_mirror_the_local_moves_find() -> None:
    meas = _on_line()
    # The ml solve's optima alone: with anchors the default also takes the midpoint with the
    # ranges solve (``batch.blend``), which is not what this test measures.
    best = locate(meas, CAL, anchors=ANCHORS, options=LocateOptions(optima="best", blend="off"))
    mean = locate(meas, CAL, anchors=ANCHORS, options=LocateOptions(optima="mean", blend="off"))
    b, m = best.by_id()[4], mean.by_id()[4]
    assert abs(b.y) > 1.0  # one of the two places
    assert abs(m.y) < 0.05 * abs(b.y)  # between them
    assert math.isclose(m.x, b.x, abs_tol=0.05)
    assert best.info["optima"] is None
    assert mean.info["optima"]["count"] == 2
    np.testing.assert_allclose(mean.info["optima"]["weights"], [0.5, 0.5], atol=1e-3)
    # The reported covariance holds the spread between the two places.
    assert m.cov[1][1] >= b.y**2
    assert m.cov[1][1] > b.cov[1][1]


def test_locate_with_one_low_is_today_s_answer_bit_for_bit() -> None:
    rng = np.random.default_rng(2)
    truth = random_layout(10, 12.0, rng)
    cal = replace(CAL, sigma_db=1.0)  # sigma / n_p 0.33: one low
    meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng)
    best = locate(meas, cal, options=LocateOptions(optima="best"))
    mean = locate(meas, cal, options=LocateOptions(optima="mean"))
    assert mean.info["optima"] is None
    assert [(n.x, n.y, n.cov) for n in mean.nodes] == [(n.x, n.y, n.cov) for n in best.nodes]
