"""Covariances, ellipses, bounds, trust flags and bidirectional modes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from snapd.estimator import Calibration, LocateOptions, Measurements, locate
from snapd.estimator.batch import report, resampling
from snapd.estimator.batch.pipeline import Fit, fit
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import RigidMap, relative_frame
from snapd.estimator.synthetic import random_layout, simulate
from snapd.estimator.trust import non_rigid_nodes
from snapd.estimator.uncertainty import (
    CHI2_2_95,
    combined_dof,
    covers,
    ellipse,
    fisher_information,
    inside_ellipse,
    mirror_place,
    predict_bound,
    reflection_probability,
    region_factor,
    relative_bound,
)

CAL = Calibration(a=-23.0, c=-37.7, sigma_db=2.3)


def test_ellipse_axes_and_angle() -> None:
    major, minor, angle = ellipse(np.array([[4.0, 0.0], [0.0, 1.0]]))
    assert major == pytest.approx(2.0 * math.sqrt(CHI2_2_95))
    assert minor == pytest.approx(math.sqrt(CHI2_2_95))
    assert abs(angle) % 180.0 == pytest.approx(0.0, abs=1e-9)


def test_fisher_information_is_patwaris() -> None:
    pos = np.array([[0.0, 0.0], [2.0, 0.0]])
    F = fisher_information(pos, np.array([0]), np.array([1]), -23.0, 2.3).toarray()
    b = (23.0 / (2.3 * math.log(10))) ** 2
    assert F[0, 0] == pytest.approx(b / 2.0**2)
    assert F[0, 2] == pytest.approx(-b / 2.0**2)
    assert F[1, 1] == pytest.approx(0.0)


def test_predicted_bound_grows_with_noise_and_falls_with_anchors() -> None:
    layout = {
        k + 1: (float(x), float(y))
        for k, (x, y) in enumerate(random_layout(12, 10.0, np.random.default_rng(1)))
    }
    low = predict_bound(layout, CAL)
    high = predict_bound(layout, Calibration(a=-23.0, sigma_db=4.6))
    assert all(high[k] == pytest.approx(2.0 * low[k]) for k in layout)
    anchored = predict_bound(layout, CAL, anchors=[1, 2, 3, 4])
    assert anchored[1] < 1e-6
    assert predict_bound(layout, CAL, max_range_m=6.0)[5] >= low[5]


@pytest.mark.slow
def test_95_ellipses_cover_the_truth_about_95_percent_in_simulation() -> None:
    # The covariance computation itself (plain least squares, where the linearized theory is
    # exact to first order), in the reported relative frame. The defaults' coverage (Huber,
    # offsets) is lower and measured in benchmarks/estimator_accuracy.py.
    inside = total = 0
    for seed in range(8):
        rng = np.random.default_rng(seed)
        truth = random_layout(20, 12.0, rng)
        meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
        p = locate(meas, CAL, options=LocateOptions(offsets="off", huber_k=None, start="mds"))
        ref = relative_frame(truth, 0, 1, 2).apply(truth)
        for k, node in enumerate(p.nodes[2:], start=2):
            e = np.array([node.x, node.y]) - ref[k]
            inside += int(float(e @ np.linalg.solve(np.array(node.cov), e)) <= CHI2_2_95)
            total += 1
    assert 0.88 <= inside / total <= 0.99


def test_defaults_95_ellipses_are_not_overconfident_in_small_networks() -> None:
    # The defaults (Huber, offsets test, multi-start) on 10-node networks in the paper's frame,
    # where the linearized covariances alone cover about 82 % (docs/benchmarks.md): the
    # bootstrap inflation and the mirror place (the two-ellipse region when the frame's reflection
    # is uncertain) must bring coverage up to about 95 %.
    inside = total = 0
    for seed in range(12):
        rng = np.random.default_rng(100 + seed)
        truth = random_layout(10, 9.5, rng)
        meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
        p = locate(meas, CAL)
        ref = relative_frame(truth, 0, 1, 2).apply(truth)
        for k, node in enumerate(p.nodes[2:], start=2):
            if node.localizable:
                inside += int(covers(node, ref[k]))
                total += 1
    assert total >= 80
    assert 0.90 <= inside / total <= 0.995


def test_reflection_probability_and_mirror_place() -> None:
    assert reflection_probability(0.0, 1.0) == pytest.approx(0.5)
    assert reflection_probability(1.96, 1.0) == pytest.approx(0.025, abs=1e-4)
    assert reflection_probability(3.0, 0.0) == 0.0
    cov = np.array([[0.3, 0.1], [0.1, 0.2]])
    m = mirror_place(1.0, 4.0, cov, 0.2)
    assert m is not None
    assert (m.x, m.y, m.p) == (1.0, -4.0, 0.2)
    assert m.cov == ((0.3, -0.1), (-0.1, 0.2))
    assert m.ellipse is not None
    assert (m.ellipse.major_m, m.ellipse.minor_m) == pytest.approx(ellipse(cov)[:2])
    # The true position of a wrongly reflected layout is inside the mirror's ellipse, not the estimate's.
    truth = np.array([1.1, -4.1])
    assert inside_ellipse(truth - np.array([m.x, m.y]), np.array(m.cov))
    assert not inside_ellipse(truth - np.array([1.0, 4.0]), cov)
    assert mirror_place(2.0, 0.0, cov, 0.2) is None  # on the axis: one place


def test_bootstrap_inflation_is_at_least_one_and_grows_with_noise() -> None:
    rng = np.random.default_rng(4)
    truth = random_layout(8, 8.0, rng)
    factors, tails = [], []
    for sigma in (0.2, 4.6):
        meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=sigma, rng=np.random.default_rng(5))
        cal = Calibration(a=CAL.a, c=CAL.c, sigma_db=sigma)
        p = locate(meas, cal, options=LocateOptions(offsets="off"))
        factors.append(p.info["bootstrap_inflation_max"])
        tails.append(p.info["bootstrap_tail"])
    assert factors[0] >= 1.0
    # Nearly linear at 0.2 dB: the replicates' scale near 1 and their tail chi²_2's (to the
    # sampling error of a 95 % quantile from 6 nodes' 24 replicates).
    assert factors[0] / tails[0] < 1.3
    assert 0.8 < tails[0] < 1.25
    assert factors[1] > factors[0]
    assert tails[1] > tails[0]  # curvature at 4.6 dB: a tail heavier than chi²_2


def test_region_factor_is_the_f_quantile_of_the_combined_degrees_of_freedom() -> None:
    assert region_factor(28) == pytest.approx(2.0 * 3.340386 / 5.991465, rel=1e-5)
    assert region_factor(0) == region_factor(math.inf) == 1.0
    # Satterthwaite: the relative variances 2 / dof of independent factors add.
    assert combined_dof(28.0, 48.0) == pytest.approx(1.0 / (1.0 / 28.0 + 1.0 / 48.0))
    assert combined_dof(400.0, 0.0) == 400.0  # a factor not estimated adds nothing
    assert math.isinf(combined_dof(0.0, math.inf))
    assert region_factor(combined_dof(28.0, 48.0)) > region_factor(28.0) > region_factor(400.0) > 1.0


def _anchored_fit(seed: int, n: int = 10) -> tuple[Fit, np.ndarray]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 9.5, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    anchors = {i + 1: (float(truth[i, 0]), float(truth[i, 1])) for i in (0, 3, 6, 9)}
    return fit(meas, CAL, anchors, LocateOptions(offsets="off")), truth


def test_bootstrap_draws_are_never_weaker_than_the_models_noise() -> None:
    # Residuals shrunk to a half and to a quarter of the fit's (the data moved to keep the same
    # prediction): both are below the model's noise, so the draws are brought up to it and the
    # replicates, hence the factors, are the same.
    f, _ = _anchored_fit(7)
    p, res = f.problem, f.result
    identity = RigidMap(R=np.eye(2), t=np.zeros(2))
    covs, _ = report._covariances(f, identity, None, f.active)
    predicted = p.links.mean - res.residuals * p.sigma
    out = []
    for shrink in (0.5, 0.25):
        r = res.residuals * shrink
        links = replace(p.links, mean=predicted + r * p.sigma)
        out.append(
            resampling.inflation(
                replace(p, links=links),
                replace(res, residuals=r),
                covs,
                identity,
                None,
                f.active,
                unknowns=report._unknowns(f, f.active),
                seed=3,
            )
        )
    np.testing.assert_allclose(out[0].factors, out[1].factors, rtol=1e-9)
    assert out[0].factors.min() >= 1.0
    free = np.setdiff1d(f.active, f.anchor_idx)
    assert set(out[0].dof[free].tolist()) == {2.0 * resampling.REPLICATES}


def test_reported_covariances_hold_the_region_factor_of_the_estimated_factors() -> None:
    # 10 nodes (bootstrapped): the residual factor's m - p and the replicates' degrees of freedom
    # combined (replicates times rank: the fewest for sensor 2, whose covariance in the paper's
    # frame has rank 1), folded into the reported covariance.
    rng = np.random.default_rng(11)
    truth = random_layout(10, 9.5, rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    p = locate(meas, CAL, options=LocateOptions(offsets="off"))
    m, unknowns = p.info["links"], 2 * 10 - 3
    expected = region_factor(combined_dof(m - unknowns, 1.0 * resampling.REPLICATES))
    assert p.info["region_factor_max"] == pytest.approx(expected, rel=1e-9)
    assert expected > region_factor(combined_dof(m - unknowns, 2.0 * resampling.REPLICATES))
    assert region_factor(combined_dof(m - unknowns, 2.0 * resampling.REPLICATES)) > region_factor(
        m - unknowns
    )


def test_repeated_samples_do_not_make_covariances_shrink_without_limit() -> None:
    rng = np.random.default_rng(9)
    truth = random_layout(10, 10.0, rng)
    few = simulate(
        truth,
        a=CAL.a,
        c=CAL.c,
        sigma_db=CAL.sigma_db,
        rng=np.random.default_rng(1),
        samples=2,
        sigma_fast_db=2.0,
    )
    many = simulate(
        truth,
        a=CAL.a,
        c=CAL.c,
        sigma_db=CAL.sigma_db,
        rng=np.random.default_rng(1),
        samples=200,
        sigma_fast_db=2.0,
    )
    # Anchored (absolute frame): no reflection of the relative frame to widen one of the two.
    anchors = {k + 1: (float(truth[k, 0]), float(truth[k, 1])) for k in (0, 1, 2)}
    var_few = np.mean([np.trace(np.array(n.cov)) for n in locate(few, CAL, anchors=anchors).nodes[3:]])
    var_many = np.mean([np.trace(np.array(n.cov)) for n in locate(many, CAL, anchors=anchors).nodes[3:]])
    # 100x the samples: only the fast part shrinks (2.3² + 2²/k), not the static shadowing.
    assert 0.5 < var_many / var_few < 1.0


def test_bidirectional_modes() -> None:
    m = Measurements.from_arrays([1, 1, 2], [2, 2, 1], [-50.0, -52.0, -60.0])
    assert links_for(m, "separate").size == 2
    merged = links_for(m, "merge")
    averaged = links_for(m, "average")
    assert merged.mean[0] == pytest.approx(-54.0)  # (-50 - 52 - 60) / 3
    assert averaged.mean[0] == pytest.approx(-55.5)  # (-51 + -60) / 2
    assert links_for(m, "separate", first=1).count.tolist() == [1, 1]


def test_rigidity_finds_the_flexible_part() -> None:
    # A rigid triangle-strip plus node 5 hanging on one link: only node 5 can move.
    pos = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [3, 3]], dtype=float)
    i = np.array([0, 0, 1, 1, 2, 3])
    j = np.array([1, 2, 2, 3, 3, 4])
    rank, moving = non_rigid_nodes(pos, i, j, np.arange(5))
    assert rank == 2 * 5 - 4
    assert moving.tolist() == [4]


def test_flip_ambiguous_node_is_flagged() -> None:
    # Node 5 is measured only by three collinear sensors (1, 6, 2): its mirror image across
    # their line fits just as well. Every other node sees non-collinear neighbours.
    truth = np.array([[0, 0], [8, 0], [4, 6], [2, 3], [4, -3], [4, 0]], dtype=float)
    pairs = [(0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3), (0, 5), (1, 5), (2, 5), (0, 4), (1, 4), (5, 4)]
    tx = [a + 1 for a, _ in pairs]
    rx = [b + 1 for _, b in pairs]
    s = [CAL.c + CAL.a * math.log10(math.dist(truth[a], truth[b])) for a, b in pairs]
    p = locate(Measurements.from_arrays(tx, rx, s), CAL, options=LocateOptions(offsets="off")).by_id()
    assert "flip_ambiguous" in p[5].flags
    assert not p[5].localizable
    assert all(p[k].localizable for k in (1, 2, 3, 4, 6))


def test_relative_bound_matches_the_papers_scaling() -> None:
    pts = random_layout(10, 10.0, np.random.default_rng(2))
    i, j = np.triu_indices(10, 1)
    b1 = relative_bound(fisher_information(pts, i, j, -23.0, 2.0))
    b2 = relative_bound(fisher_information(pts, i, j, -23.0, 4.0))
    np.testing.assert_allclose(b2, 2.0 * b1)


def test_flip_tests_of_all_nodes_at_once_equal_the_per_node_test() -> None:
    from snapd.estimator.trust import flip_ambiguous, flip_ambiguous_nodes

    for seed in range(4):
        rng = np.random.default_rng(seed)
        truth = random_layout(60, 25.0, rng)
        meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng, max_range_m=9.0)
        links = links_for(meas, "average" if seed % 2 else "separate")
        pos = truth + rng.normal(0.0, 0.5, truth.shape)
        e = rng.normal(0.0, 1.0, links.size)
        gain = -rng.uniform(0.5, 4.0, links.size)  # weak links: some nodes can be mirrored
        each = [flip_ambiguous(pos, links, e, gain, k) for k in range(links.n_nodes)]
        assert any(each)
        assert not all(each)
        assert flip_ambiguous_nodes(pos, links, e, gain).tolist() == each
