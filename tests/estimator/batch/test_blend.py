"""With anchors, the ml solve reported at the midpoint with the ranges solve (``batch.blend``): the
midpoint node by node of the two solves each option gives alone, the anchors left where both put
them, anchor-free and other solvers untouched, and the shift reported."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from snapd.estimator import Calibration, LocateOptions, locate
from snapd.estimator.batch import blend, pipeline, report
from snapd.estimator.model import Measurements
from snapd.estimator.synthetic import random_layout, simulate

# sigma / n_p = 1.7 (Patwari's office), twelve sensors.
CAL = Calibration(a=-23.0, c=-40.0, sigma_db=3.9)
OPTS = LocateOptions(covariance=False)


def _network(seed: int, n: int = 12) -> tuple[np.ndarray, Measurements, dict[int, tuple[float, float]]]:
    rng = np.random.default_rng(seed)
    truth = random_layout(n, 3.0 * math.sqrt(n), rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=CAL.sigma_db, rng=rng)
    anchors = {k + 1: (float(truth[k, 0]), float(truth[k, 1])) for k in (0, 1, 2, 3)}
    return truth, meas, anchors


def test_with_anchors_each_moved_node_is_at_the_midpoint_of_the_two_solves() -> None:
    _, meas, anchors = _network(4)
    mixed = pipeline.fit(meas, CAL, anchors, OPTS)
    ml = pipeline.fit(meas, CAL, anchors, replace(OPTS, blend="off"))
    ranges = pipeline.fit(meas, CAL, anchors, replace(OPTS, solver="ranges"))
    moved = np.setdiff1d(ml.active, ml.anchor_idx)
    expected = 0.5 * (ml.result.positions[moved] + ranges.result.positions[moved])
    assert np.allclose(mixed.result.positions[moved], expected, rtol=0.0, atol=1e-12)
    assert np.array_equal(mixed.result.positions[ml.anchor_idx], ml.result.positions[ml.anchor_idx])
    assert mixed.blend_offset is not None
    half = 0.5 * (ranges.result.positions[moved] - ml.result.positions[moved])
    assert np.allclose(mixed.blend_offset[moved], half, rtol=0.0, atol=1e-12)
    assert np.all(mixed.blend_offset[ml.anchor_idx] == 0.0)
    assert blend.shift_m(mixed.blend_offset, moved) > 0.0
    # The cost is the ml objective at the midpoint, not at its optimum: no lower.
    assert mixed.result.cost >= ml.result.cost - 1e-9
    assert ml.blend_offset is None


def test_anchor_free_and_other_solvers_are_left_alone() -> None:
    _, meas, anchors = _network(5)
    free = pipeline.fit(meas, CAL, {}, OPTS)
    off = pipeline.fit(meas, CAL, {}, replace(OPTS, blend="off"))
    assert free.blend_offset is None
    assert np.array_equal(free.result.positions, off.result.positions)
    ranges = pipeline.fit(meas, CAL, anchors, replace(OPTS, solver="ranges"))
    assert ranges.blend_offset is None
    assert not pipeline.blends(replace(OPTS, solver="gauss-newton"))


def test_midpoint_moves_only_the_nodes_asked() -> None:
    _, meas, anchors = _network(6)
    fit = pipeline.fit(meas, CAL, anchors, replace(OPTS, blend="off"))
    other = fit.result.positions + np.array([2.0, -1.0])
    moved = np.array([4, 5], dtype=np.intp)
    out = blend.midpoint(fit.problem, fit.result, other, moved)
    assert np.allclose(out.positions[moved], fit.result.positions[moved] + np.array([1.0, -0.5]))
    rest = np.setdiff1d(np.arange(fit.result.positions.shape[0]), moved)
    assert np.array_equal(out.positions[rest], fit.result.positions[rest])
    offset = out.positions - fit.result.positions
    assert math.isclose(blend.shift_m(offset, moved), math.hypot(1.0, 0.5), rel_tol=1e-12)
    assert blend.shift_m(offset, np.zeros(0, dtype=np.intp)) == 0.0
    spread = blend.between(offset)
    assert np.allclose(spread[4], [[1.0, -0.5], [-0.5, 0.25]])
    assert np.all(spread[rest] == 0.0)


def test_locate_reports_the_shift_and_widens_the_covariance_by_the_two_solves_spread() -> None:
    _truth, meas, anchors = _network(7)
    opts = LocateOptions(seed=3)
    p = locate(meas, CAL, anchors=anchors, options=opts)
    fit = pipeline.fit(meas, CAL, anchors, opts)
    assert fit.blend_offset is not None
    moved = np.setdiff1d(fit.active, fit.anchor_idx)
    assert math.isclose(p.info["blend_shift_m"], blend.shift_m(fit.blend_offset, moved), rel_tol=1e-12)
    # The ml solve's covariance at the same midpoint, plus the spread: the reported one.
    plain = pipeline.Fit(**{f: getattr(fit, f) for f in fit.__dataclass_fields__ if f != "blend_offset"})
    narrow = report.build(meas, plain, opts)
    for k, (wide, base) in enumerate(zip(p.nodes, narrow.nodes, strict=True)):
        added = np.array(wide.cov) - np.array(base.cov)
        assert np.allclose(added, blend.between(fit.blend_offset)[k], rtol=1e-9, atol=1e-12)
    assert locate(meas, CAL).info["blend_shift_m"] is None


def test_residual_scale_is_the_robust_std_net_of_the_unknowns() -> None:
    rng = np.random.default_rng(11)
    e = rng.normal(0.0, 1.0, 40_000)
    assert abs(blend.residual_scale(e, 0) - 1.0) < 0.02
    assert abs(blend.residual_scale(2.0 * e, 0) - 2.0) < 0.04
    assert math.isclose(blend.residual_scale(e, 20_000), blend.residual_scale(e, 0) * math.sqrt(2.0))
    assert math.isnan(blend.residual_scale(e[:5], 5))


def test_misfit_only_where_the_residuals_are_significantly_wider() -> None:
    rng = np.random.default_rng(12)
    # A fit's residuals at the model's std (17 unknowns absorbed from 45 links): the test holds its
    # level, no misfit in 200 draws.
    fitted = math.sqrt(28 / 45)
    assert not any(blend.misfit(rng.normal(0.0, fitted, 45), 17) for _ in range(200))
    assert blend.misfit(rng.normal(0.0, 1.4, 435), 57)
    assert not blend.misfit(rng.normal(0.0, 1.1 * fitted, 45), 17)  # wider, not significantly
    assert not blend.misfit(np.zeros(3), 3)
    # Fewer residual degrees of freedom than unknowns: no test, however wide.
    assert not blend.misfit(rng.normal(0.0, 5.0, 10), 7)
    assert blend.misfit(rng.normal(0.0, 5.0, 14), 7)


def test_anchor_free_the_ranges_solve_alone_when_the_residuals_are_far_wider() -> None:
    # Shadowing of 8 dB where the calibration says 3.9: the ml fit's residuals fail the test.
    rng = np.random.default_rng(13)
    truth = random_layout(20, 3.0 * math.sqrt(20), rng)
    meas = simulate(truth, a=CAL.a, c=CAL.c, sigma_db=8.0, rng=rng)
    fit = pipeline.fit(meas, CAL, {}, OPTS)
    ranges = pipeline.fit(meas, CAL, {}, replace(OPTS, solver="ranges"))
    assert fit.ranges_alone
    assert fit.problem.domain == "range"
    assert np.array_equal(fit.result.positions, ranges.result.positions)
    off = pipeline.fit(meas, CAL, {}, replace(OPTS, blend="off"))
    assert not off.ranges_alone
    assert off.problem.domain == "rss"
    # Where the model holds, the ml solve is kept.
    _, held, _ = _network(14, n=20)
    assert not pipeline.fit(held, CAL, {}, OPTS).ranges_alone
