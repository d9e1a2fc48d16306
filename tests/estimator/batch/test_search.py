"""The local moves after the multi-start (``batch.search``): a folded small network unfolded, the
node cost they rank places by, and where they do not apply."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from snapd.estimator import Calibration, LocateOptions, locate, starts
from snapd.estimator.batch import pipeline, search, solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.excess import ExcessLoss
from snapd.estimator.model import Measurements, link_channel
from snapd.estimator.synthetic import random_layout, simulate

CAL = Calibration(a=-30.0, c=-40.0, sigma_db=6.0)
OPTS = LocateOptions(covariance=False, offsets="off", shadowing="uniform")


def _folded() -> tuple[np.ndarray, Measurements]:
    """8 sensors in 10 x 10 m, sigma / n_p = 2: seed 11 is one the multi-start alone leaves folded."""
    rng = np.random.default_rng(11)
    truth = random_layout(8, 10.0, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    return truth, meas


def _problem(meas: Measurements, *, huber_k: float | None = 1.345, offsets: bool = False) -> solver.Problem:
    links = links_for(meas, "average")
    channel = link_channel(links, CAL, meas.node_ids)
    return solver.Problem(
        links, channel, solver.rss_sigma(links, CAL.sigma_db), huber_k=huber_k, offsets=offsets
    )


def _multi_start_only(p: solver.Problem) -> solver.BatchResult:
    """The multi-start as it was before the local moves: the best of its three starts' solves."""
    ranges = starts.pair_ranges(p.links, p.channel)
    bases: dict[str, np.ndarray] = {}
    best: solver.BatchResult | None = None
    for name in pipeline.start_names("auto", p.n_nodes):
        x0 = pipeline._start_positions(name, ranges, ranges, 0, bases)
        res = solver.levenberg_marquardt(p, x0, max_iterations=200)
        if best is None or res.cost < best.cost:
            best = res
    assert best is not None
    return best


def test_local_moves_unfold_a_network_the_multi_start_leaves_folded() -> None:
    truth, meas = _folded()
    p = _problem(meas)
    before = _multi_start_only(p)
    active = np.arange(p.n_nodes, dtype=np.intp)
    after = search.relocate(p, before, active=active)
    assert after.kept >= 1
    assert after.result.cost < before.cost - 0.5
    assert aligned_rmse(before.positions, truth) > 3.0  # folded: 3.66 m
    assert aligned_rmse(after.result.positions, truth) < 2.2  # unfolded: 1.91 m
    # locate's default search ends there too (the same problem: offsets off, uniform shadowing).
    served = locate(meas, CAL, options=OPTS).by_id()
    xy = np.array([[served[int(k)].x, served[int(k)].y] for k in meas.node_ids])
    assert aligned_rmse(xy, truth) < 2.2
    # Started at its own answer the search keeps it: no move lowers the cost further.
    again = search.relocate(p, after.result, active=active)
    assert again.kept == 0
    assert again.result.cost == after.result.cost


def test_node_costs_are_the_total_cost_change_of_moving_one_node() -> None:
    rng = np.random.default_rng(3)
    _, meas = _folded()
    mixture = ExcessLoss(weight=0.2, scale=2.0, k=1.345)
    for huber_k, offsets, excess in (
        (1.345, False, None),
        (None, False, None),
        (1.345, True, None),
        (1.345, False, mixture),
    ):
        p = replace(_problem(meas, huber_k=huber_k, offsets=offsets), excess=excess)
        res = solver.levenberg_marquardt(p, rng.uniform(0.0, 10.0, (p.n_nodes, 2)), max_iterations=50)
        node = 4
        places = rng.uniform(-2.0, 12.0, (5, 2))
        here = search.node_costs(p, res, node, res.positions[node][None, :])[0]
        state = solver.initial_state(p, res.positions)
        if offsets:
            state[2 * p.n_nodes :] = np.concatenate([res.tx_offset, res.rx_offset])
        base = solver.total_cost(p, state)
        for place, cost in zip(places, search.node_costs(p, res, node, places), strict=True):
            moved = state.copy()
            moved[2 * node : 2 * node + 2] = place
            assert math.isclose(solver.total_cost(p, moved) - base, cost - here, rel_tol=1e-9, abs_tol=1e-9)


def test_large_networks_and_anchors_are_left_alone() -> None:
    rng = np.random.default_rng(5)
    truth = random_layout(search.SEARCH_LIMIT + 1, 30.0, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng, max_range_m=12.0)
    p = _problem(meas)
    res = solver.levenberg_marquardt(p, truth, max_iterations=5)
    out = search.relocate(p, res, active=np.arange(p.n_nodes, dtype=np.intp))
    assert (out.kept, out.solves) == (0, 0)
    assert out.result is res
    # Anchored: the folded network with its first three sensors held at their true places.
    truth8, meas8 = _folded()
    anchors = np.array([0, 1, 2], dtype=np.intp)
    links = links_for(meas8, "average")
    held = solver.Problem(
        links,
        link_channel(links, CAL, meas8.node_ids),
        solver.rss_sigma(links, CAL.sigma_db),
        anchor_idx=anchors,
        anchor_xy=truth8[anchors],
    )
    start = solver.levenberg_marquardt(held, truth8 + rng.normal(0.0, 3.0, truth8.shape), max_iterations=200)
    moved = search.relocate(held, start, active=np.arange(8, dtype=np.intp))
    assert moved.result.cost <= start.cost
    assert np.abs(moved.result.positions[anchors] - truth8[anchors]).max() < 0.1
