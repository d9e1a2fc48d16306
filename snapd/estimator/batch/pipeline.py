"""The batch pipeline behind ``api.locate``: links, starts, the solve, the best of several starts.

``fit`` returns the raw solve (node index order, the solver's own frame or the anchors' frame);
``report.build`` adds the frame, uncertainty and trust and returns ``Positions``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from snapd.estimator import offsets, shadowing, starts, trust
from snapd.estimator.arrays import unique_ints
from snapd.estimator.batch import blend, debias, mixture, search, selfcal, solver, walls
from snapd.estimator.bidirectional import links_for
from snapd.estimator.calibration import Calibration, units_per_db
from snapd.estimator.coordinates import procrustes
from snapd.estimator.excess import link_weights
from snapd.estimator.limits import MULTI_START_LIMIT
from snapd.estimator.model import (
    MIN_DISTANCE_M,
    Channel,
    FloatArray,
    IntArray,
    Links,
    MeasurementError,
    Measurements,
    distances,
    link_channel,
)
from snapd.estimator.options import LocateOptions

# The shadowing slope and the solve are alternated at most this often, until the slope moves by
# less than SLOPE_TOLERANCE (a few rounds on real data: docs/benchmarks.md).
SLOPE_ROUNDS = 10
SLOPE_TOLERANCE = 0.005
# "auto" looks for a slope only with at least this many links per node (4 per coordinate): with
# fewer, the leverages are too large for the test to hold its level (docs/benchmarks.md).
SLOPE_MIN_LINKS_PER_NODE = 8
# The residuals' leverages (for the slope's estimate) need a dense SVD of the whitened design:
# up to this many columns (unknowns plus node means); above, the raw residuals are used, whose
# slope estimate is biased low (the slope is then found less often, never invented).
LEVERAGE_LIMIT = 1200
# When "auto" leaves offsets out of the positions (too few links to tell them from geometry, or
# the likelihood-ratio test), networks up to this many nodes still get the offsets model solved,
# from the reported layout and with both directions of each link apart, for the ``biased`` flag
# and the per-node offsets alone: a hot transmitter shows in the two directions' difference,
# which no layout explains. The positions stay the plain model's (issue 12: at 5 sensors, offsets
# in the positions cost more accuracy than the bias does; docs/benchmarks.md).
DIAGNOSTIC_LIMIT = 50


@dataclass(frozen=True, slots=True)
class Fit:
    """A solved problem and how it was solved."""

    problem: solver.Problem
    result: solver.BatchResult
    start: str
    tried: tuple[tuple[str, float], ...]  # (start, final cost) of every start tried
    active: IntArray  # node indices with at least one link
    anchor_idx: IntArray
    absolute: bool
    shadowing_slope: float = 0.0  # beta of ``shadowing``: 0 for the uniform model
    calibration: selfcal.Refinement | None = None  # self-calibration (``selfcal``), None: not tried
    # The offsets model solved for the ``biased`` flag only (``DIAGNOSTIC_LIMIT``), or None.
    diagnostic: tuple[solver.Problem, solver.BatchResult] | None = None
    # ``debias``: the factor the layout's size was corrected by (1.0: left alone) and the
    # replicates' scale it came from (None: not measured).
    size_factor: float = 1.0
    replicate_scale: float | None = None
    # ``optima = "mean"``: the optima averaged into the result (``batch.mixture``), None: the
    # best solve alone.
    optima: mixture.Mixture | None = None
    # ``blend``: each node's move from the ml solve to the midpoint with the ranges solve, (n, 2) m
    # (half the two solves' difference; None: not blended).
    blend_offset: FloatArray | None = None
    # ``blend``, anchor-free: the ranges solve reported alone, the ml fit's residuals being far
    # wider than the calibration says (``blend.misfit``).
    ranges_alone: bool = False


def validate(
    meas: Measurements, calibration: Calibration, anchors: Mapping[int, tuple[float, float]]
) -> None:
    """Raise MeasurementError for input no solve can use."""
    if meas.rssi.shape[0] == 0:
        raise MeasurementError("no measurements: at least one RSSI sample is needed")
    if calibration.a == 0.0 or not math.isfinite(calibration.a):
        raise MeasurementError("calibration a = 0 means RSSI does not depend on distance")
    if not (calibration.sigma_db > 0.0 and math.isfinite(calibration.sigma_db)):
        raise MeasurementError("calibration sigma_db must be a positive number")
    for node_id, xy in anchors.items():
        meas.index_of(int(node_id))
        if len(xy) != 2 or not all(math.isfinite(float(v)) for v in xy):
            raise MeasurementError(f"anchor {node_id}: position {xy!r} is not two finite numbers")


def _start_positions(
    name: str,
    ranges: starts.PairRanges,
    start_ranges: starts.PairRanges,
    seed: int,
    bases: dict[str, FloatArray] | None = None,
) -> FloatArray:
    """One start's layout; ``bases`` keeps the MDS-MAP layout that the SMACOF starts refine, so
    that trying several starts computes it once."""
    if name == "trilateration":
        return starts.trilateration(start_ranges)
    cache = {} if bases is None else bases
    if "mds-map" not in cache:
        cache["mds-map"] = starts.mds_map(ranges, seed=seed)
    base = cache["mds-map"]
    if name in ("mds", "mds-map"):
        return base.copy()
    if name == "smacof":
        return starts.smacof(ranges, base, weight_power=2.0)
    if name == "smacof-unweighted":
        return starts.smacof(ranges, base, weight_power=0.0)
    if name == "smacof-short":
        return starts.smacof(ranges, base, weight_power=2.0, iterations=30)
    raise ValueError(name)


def start_names(option: str, n_nodes: int) -> tuple[str, ...]:
    """The starts that an option tries, in order (the best final likelihood wins)."""
    if option == "auto":
        if n_nodes > MULTI_START_LIMIT:
            return ("smacof",)
        return ("mds-map", "smacof", "smacof-unweighted")
    if option == "multi":
        return ("mds-map", "smacof", "smacof-unweighted", "trilateration")
    return (option,)


def make_problem(
    links: Links,
    channel: Channel,
    calibration: Calibration,
    opts: LocateOptions,
    anchor_idx: IntArray,
    anchor_xy: FloatArray,
    offsets: bool,
    offset_sigma: float | None = None,
) -> solver.Problem:
    """The solve's problem; ``offset_sigma`` (in the readings' unit) replaces the offsets' prior
    std of the options (``offset_sigma_db``, in dB) when given."""
    sigma = solver.rss_sigma(links, calibration.sigma_db, separate_pairs=opts.bidirectional == "separate")
    common = {
        "anchor_idx": anchor_idx,
        "anchor_xy": anchor_xy,
        "anchor_sigma_m": opts.anchor_sigma_m,
    }
    if opts.solver == "ml":
        return solver.Problem(
            links,
            channel,
            sigma,
            huber_k=opts.huber_k,
            offsets=offsets,
            # The option is in dB; the readings (and so the offsets) are in the calibration's unit.
            offset_sigma_db=option_offset_sigma(opts, calibration) if offset_sigma is None else offset_sigma,
            **common,  # type: ignore[arg-type]
        )
    proportional = opts.solver == "ranges"
    rs = solver.range_sigma(links, channel, sigma, proportional=proportional)
    return solver.Problem(
        links,
        channel,
        sigma,
        domain="range",
        range_sigma=rs,
        huber_k=opts.huber_k if proportional else None,
        **common,  # type: ignore[arg-type]
    )


def use_offsets(opts: LocateOptions, links: Links, active: IntArray) -> bool:
    """Offsets are estimated when asked, or ("auto") when ``offsets.testable`` says the network
    can tell them from geometry."""
    if opts.solver != "ml" or opts.offsets == "off":
        return False
    if opts.offsets == "on":
        return True
    pairs = int(
        unique_ints(np.minimum(links.tx, links.rx) * links.n_nodes + np.maximum(links.tx, links.rx)).size
    )
    return offsets.testable(links.degree()[active].tolist(), pairs)


def offset_prior(meas: Measurements, calibration: Calibration, opts: LocateOptions) -> float | None:
    """The offsets' prior std (readings' unit) that "auto" first solves and judges them under, or
    None for the option's: the spread the pairs' two directions measure
    (``offsets.measured_sigma``) when it is below the option's. Walls, a fold and the layout bias
    both directions of a pair alike, so the spread of ``t_i + r_i`` the positions can see is judged
    by the half of the data that none of them enters (issue 12, the hall: offsets of +-10 to 50 dB
    that absorbed walls against a measured 1 dB; docs/benchmarks.md); offsets that pass are
    solved again under the option's prior (``_keep_significant_offsets``)."""
    if opts.offsets != "auto":
        return None
    u, std = trust.asymmetry(links_for(meas, "separate"))
    measured = offsets.measured_sigma(u, std)
    return measured if measured is not None and measured < option_offset_sigma(opts, calibration) else None


def option_offset_sigma(opts: LocateOptions, calibration: Calibration) -> float:
    """The options' prior std on each offset (``offset_sigma_db``) in the readings' unit."""
    return opts.offset_sigma_db * abs(units_per_db(calibration.unit))


def fit(
    meas: Measurements,
    calibration: Calibration,
    anchors: Mapping[int, tuple[float, float]],
    opts: LocateOptions,
) -> Fit:
    """Solve from every start the options ask for and keep the lowest cost."""
    validate(meas, calibration, anchors)
    links = links_for(meas, opts.bidirectional)
    channel = link_channel(links, calibration, meas.node_ids)
    degree = links.degree()
    active = np.flatnonzero(degree > 0).astype(np.intp)
    absolute = opts.frame == "absolute" or (opts.frame == "auto" and len(anchors) >= 3)
    if absolute and len(anchors) < 3:
        raise MeasurementError(
            f"the absolute frame needs at least 3 anchors with known positions, got {len(anchors)}"
        )
    if absolute:
        ids = sorted(int(k) for k in anchors)
        anchor_idx = np.array([meas.index_of(k) for k in ids], dtype=np.intp)
        anchor_xy = np.array([anchors[k] for k in ids], dtype=np.float64).reshape(-1, 2)
    else:
        anchor_idx = np.zeros(0, dtype=np.intp)
        anchor_xy = np.zeros((0, 2))
    with_offsets = use_offsets(opts, links, active)
    prior = offset_prior(meas, calibration, opts) if with_offsets else None
    problem = make_problem(links, channel, calibration, opts, anchor_idx, anchor_xy, with_offsets, prior)
    # Every layout a solve ended at (the starts' and the local moves'): the other lows.
    seen: list[FloatArray] = []
    best, tried, layouts = _solve_starts(
        meas, links, problem, calibration, opts, anchor_idx, anchor_xy, seen=seen
    )
    result = best[1]
    # Walls: the excess-loss mixture when the residuals call for it (``walls``), a loss lowering
    # the reading in dBm and raising it in ADC counts.
    sign = 1.0 if units_per_db(calibration.unit) > 0 else -1.0
    problem, result, _ = walls.fit(
        problem, result, layouts, mode=opts.excess_loss, sign=sign, max_iterations=opts.max_iterations
    )
    # Self-calibration before the offsets' test (a wrong c would otherwise pass for a common
    # offset) and once more on the final model (offsets and shadowing slope settled).
    a0 = calibration.a
    c0 = calibration.c + calibration.a * math.log10(calibration.b)
    refine = {
        "absolute": absolute,
        "mode": opts.calibrate,
        "max_iterations": opts.max_iterations,
        "per_db": abs(units_per_db(calibration.unit)),  # the prior on c is in dB
    }
    problem, result, cal = selfcal.refine(problem, result, a0=a0, c0=c0, **refine)  # type: ignore[arg-type]
    if selfcal.moved(cal):
        # The starts were laid out with the handed calibration's ranges: a calibration that moved
        # this much can leave the solve in that layout's basin, so the starts are tried again.
        again, more, layouts = _solve_starts(
            meas, links, problem, calibration, opts, anchor_idx, anchor_xy, (cal.da, cal.dc), seen
        )
        tried += [(f"{name} (refined calibration)", cost) for name, cost in more]
        if math.isfinite(again[1].cost) and again[1].cost < result.cost:
            best, result = again, again[1]
            problem, result, cal = selfcal.refine(problem, result, a0=a0, c0=c0, again=cal, **refine)  # type: ignore[arg-type]
    if problem.offsets and opts.offsets == "auto":
        option_sigma = option_offset_sigma(opts, calibration)
        problem, result = _keep_significant_offsets(problem, result, opts, layouts, prior, option_sigma, seen)
        if not problem.offsets:
            # The walls were tested on the offsets' residuals, whose offsets can absorb them.
            problem, result = _walls_again(problem, result, layouts, opts, sign)
    slope = 0.0
    enough = links.size >= SLOPE_MIN_LINKS_PER_NODE * active.shape[0] or opts.shadowing != "auto"
    if opts.solver == "ml" and opts.shadowing != "uniform" and enough:
        problem, result, slope = _fit_shadowing_slope(problem, result, calibration, opts)
        if slope != 0.0 and searches(opts):
            # The slope reweighs the links: a fold the uniform model kept can now be worth undoing.
            result = search.relocate(
                problem, result, active=active, max_iterations=opts.max_iterations, seen=seen
            ).result
    if cal.refined:
        problem, result, cal = selfcal.refine(problem, result, a0=a0, c0=c0, again=cal, **refine)  # type: ignore[arg-type]
    averaged = None
    if opts.optima == "mean" and opts.solver == "ml":
        outcome = mixture.combine(problem, result, seen, active=active, max_iterations=opts.max_iterations)
        result, averaged = outcome.result, outcome.mixture
    size = debias.Correction(result, 1.0, None)
    if opts.debias == "scale" and opts.solver == "ml":
        size = debias.correct(
            problem, result, active, anchor_idx, seed=opts.seed, max_iterations=opts.max_iterations
        )
        result = size.result
    blend_offset = None
    ranges_alone = False
    if blends(opts) and absolute:
        result, blend_offset = _blend_with_ranges(
            meas, links, problem, result, calibration, opts, anchor_idx, anchor_xy, active
        )
    elif blends(opts) and blend.misfit(
        _calibration_residuals(problem, result, calibration, opts), _unknowns(problem, active)
    ):
        ranged = _ranges_solve(meas, links, problem, calibration, opts, anchor_idx, anchor_xy)
        if ranged is not None:
            problem, result = ranged
            ranges_alone = True
    diagnostic = None
    if opts.offsets == "auto" and opts.solver == "ml" and not problem.offsets:
        shift = (cal.da, cal.dc) if cal.refined else (0.0, 0.0)
        diagnostic = offsets_diagnostic(meas, calibration, opts, anchor_idx, anchor_xy, result, active, shift)
    return Fit(
        problem,
        result,
        best[0],
        tuple(tried),
        active,
        anchor_idx,
        absolute,
        slope,
        cal,
        diagnostic,
        size.factor,
        size.replicate_scale,
        averaged,
        blend_offset,
        ranges_alone,
    )


def blends(opts: LocateOptions) -> bool:
    """Whether the ml solve is set beside the ranges solve (``batch.blend``): solver "ml", unless
    ``blend = "off"``. In the absolute frame it is reported at their midpoint; anchor-free the
    ranges solve is reported alone when the ml fit's residuals fail ``blend.misfit``."""
    return opts.blend == "auto" and opts.solver == "ml"


def _ranges_solve(
    meas: Measurements,
    links: Links,
    problem: solver.Problem,
    calibration: Calibration,
    opts: LocateOptions,
    anchor_idx: IntArray,
    anchor_xy: FloatArray,
) -> tuple[solver.Problem, solver.BatchResult] | None:
    """The problem and solve that ``solver = "ranges"`` gives on its own (its multi-start, on
    ``problem``'s channel); None when it does not end at finite positions."""
    ranged = replace(opts, solver="ranges")
    rproblem = make_problem(links, problem.channel, calibration, ranged, anchor_idx, anchor_xy, False)
    (_, out), _, _ = _solve_starts(meas, links, rproblem, calibration, ranged, anchor_idx, anchor_xy)
    if not np.all(np.isfinite(out.positions)):
        return None
    return rproblem, out


def _calibration_residuals(
    problem: solver.Problem, result: solver.BatchResult, calibration: Calibration, opts: LocateOptions
) -> FloatArray:
    """The fit's link residuals in units of the calibration's std per link (``rss_sigma`` of its
    ``sigma_db``, without the shadowing slope's reweighting): what ``blend.misfit`` judges. A
    slope spreads the links' stds about the calibration's; the residuals whitened by those are
    not a measure of how far the channel exceeds the calibration."""
    separate = opts.bidirectional == "separate"
    base = solver.rss_sigma(problem.links, calibration.sigma_db, separate_pairs=separate)
    return np.asarray(result.residuals * problem.sigma / base, dtype=np.float64)


def _unknowns(problem: solver.Problem, active: IntArray) -> int:
    """The unknowns a fit of the active nodes absorbs: positions less the relative frame's 3, and
    the offsets when estimated."""
    n = int(active.shape[0])
    return 2 * n - 3 + (2 * n if problem.offsets else 0)


def _blend_with_ranges(
    meas: Measurements,
    links: Links,
    problem: solver.Problem,
    result: solver.BatchResult,
    calibration: Calibration,
    opts: LocateOptions,
    anchor_idx: IntArray,
    anchor_xy: FloatArray,
    active: IntArray,
) -> tuple[solver.BatchResult, FloatArray | None]:
    """``result`` at the midpoint with the solve that ``solver = "ranges"`` gives on its own (its
    multi-start, on ``problem``'s channel), and each node's move there ((n, 2) m; None when the
    ranges solve failed and ``result`` is returned as it is)."""
    ranged = _ranges_solve(meas, links, problem, calibration, opts, anchor_idx, anchor_xy)
    if ranged is None:
        return result, None
    moved = np.setdiff1d(active, anchor_idx).astype(np.intp)
    out = blend.midpoint(problem, result, ranged[1].positions, moved)
    return out, out.positions - result.positions


def _solve_starts(
    meas: Measurements,
    links: Links,
    problem: solver.Problem,
    calibration: Calibration,
    opts: LocateOptions,
    anchor_idx: IntArray,
    anchor_xy: FloatArray,
    shift: tuple[float, float] = (0.0, 0.0),
    seen: list[FloatArray] | None = None,
) -> tuple[tuple[str, solver.BatchResult], list[tuple[str, float]], list[FloatArray]]:
    """Solve ``problem`` from every start the options ask for: the best (name, solve), the cost of
    each start and the start layouts. The starts' ranges come from ``problem``'s channel (and for
    ``first_readings``, the calibration's shifted by the self-calibration's ``shift``). ``seen``,
    when given, gets every solve's final layout (the local moves' too)."""
    channel = problem.channel
    absolute = anchor_idx.shape[0] > 0
    ranges = starts.pair_ranges(links, channel)
    start_ranges = ranges
    if opts.first_readings is not None:
        early = links_for(meas, opts.bidirectional, first=opts.first_readings)
        da, dc = shift
        early_channel = selfcal.shifted(link_channel(early, calibration, meas.node_ids), da, dc)
        start_ranges = starts.pair_ranges(early, early_channel)
    best: tuple[str, solver.BatchResult] | None = None
    tried: list[tuple[str, float]] = []
    bases: dict[str, FloatArray] = {}
    layouts: list[FloatArray] = []
    active = int((links.degree() > 0).sum())
    for name in start_names(opts.start, active):
        x0 = _start_positions(name, ranges, start_ranges, opts.seed, bases)
        if absolute:
            m = procrustes(x0[anchor_idx], anchor_xy)
            x0 = m.apply(x0)
        layouts.append(x0)
        if opts.solver == "gauss-newton":
            res = solver.gauss_newton(problem, x0, iterations=opts.max_iterations)
        else:
            res = solver.levenberg_marquardt(problem, x0, max_iterations=opts.max_iterations)
        tried.append((name, res.cost))
        if seen is not None and math.isfinite(res.cost):
            seen.append(res.positions)
        if best is None or (math.isfinite(res.cost) and res.cost < best[1].cost):
            best = (name, res)
    assert best is not None
    if searches(opts):
        moved = search.relocate(
            problem,
            best[1],
            active=np.flatnonzero(links.degree() > 0),
            max_iterations=opts.max_iterations,
            seen=seen,
        )
        if moved.kept:
            tried.append((f"{best[0]} + {moved.kept} local moves", moved.result.cost))
            best = (best[0], moved.result)
    return best, tried, layouts


def searches(opts: LocateOptions) -> bool:
    """Whether the solve adds ``search.relocate``'s local moves: with the multi-start's own starts
    and Levenberg-Marquardt (a named start or the paper's Gauss-Newton is solved as asked)."""
    return opts.start in ("auto", "multi") and opts.solver != "gauss-newton"


def offsets_diagnostic(
    meas: Measurements,
    calibration: Calibration,
    opts: LocateOptions,
    anchor_idx: IntArray,
    anchor_xy: FloatArray,
    result: solver.BatchResult,
    active: IntArray,
    shift: tuple[float, float] = (0.0, 0.0),
) -> tuple[solver.Problem, solver.BatchResult] | None:
    """The offsets model (directions apart) solved from ``result``'s layout, for the flag only,
    with the calibration shifted as the self-calibration moved it (``shift``: da, dc); None above
    ``DIAGNOSTIC_LIMIT`` active nodes or when it does not converge to a finite cost."""
    if not 3 <= active.shape[0] <= DIAGNOSTIC_LIMIT:
        return None
    links = links_for(meas, "separate")
    channel = selfcal.shifted(link_channel(links, calibration, meas.node_ids), *shift)
    separate = replace(opts, bidirectional="separate")
    problem = make_problem(links, channel, calibration, separate, anchor_idx, anchor_xy, True)
    out = solver.levenberg_marquardt(problem, result.positions, max_iterations=opts.max_iterations)
    return (problem, out) if math.isfinite(out.cost) else None


def _slope_at(problem: solver.Problem, result: solver.BatchResult, z: FloatArray) -> shadowing.SlopeFit:
    """The slope's estimate from the residuals of a solve, with the solve's absorption undone.

    Without offsets in the model the per-node means are cleared first (``without_node_means``)
    and counted in the leverages as unknowns; with offsets the residuals are already net of them.
    """
    links = problem.links
    e = result.residuals * problem.sigma
    extra = 0 if problem.offsets else 2 * problem.n_nodes
    if not problem.offsets:
        e = shadowing.without_node_means(e, links)
    if problem.n_state + extra > LEVERAGE_LIMIT:
        return shadowing.estimate_slope(e, z)
    v = solver.result_state(problem, result)
    _, J = solver.link_residuals(problem, v)
    _, PJ, _ = solver.prior_rows(problem, v)
    w = np.sqrt(link_weights(result.residuals, problem.huber_k, problem.excess))
    rows_links = J.toarray() * w[:, None]
    rows_prior = PJ.toarray()
    if not problem.offsets:
        means = shadowing.node_design(links).toarray() / problem.sigma[:, None]
        rows_links = np.hstack([rows_links, means * w[:, None]])
        rows_prior = np.hstack([rows_prior, np.zeros((rows_prior.shape[0], extra))])
    h = shadowing.leverages(np.vstack([rows_links, rows_prior]), links.size)
    return shadowing.estimate_slope(e, z, h)


def _log_ranges(problem: solver.Problem, result: solver.BatchResult, covariate: str) -> FloatArray:
    """``log10`` of the slope's covariate per link: the fitted distance, or the measured range."""
    if covariate == "power":
        return shadowing.log_range(solver.range_measurements(problem.links, problem.channel))
    d = distances(result.positions, problem.links.tx, problem.links.rx)
    return shadowing.log_range(np.maximum(d, MIN_DISTANCE_M))


def _fit_shadowing_slope(
    problem: solver.Problem, result: solver.BatchResult, calibration: Calibration, opts: LocateOptions
) -> tuple[solver.Problem, solver.BatchResult, float]:
    """Alternate the shadowing slope's estimate (residuals at the fit) and the solve.

    Each round estimates the slope from the residuals of the last solve (``_slope_at``), sets
    every link's std from it and the covariate (the fitted distance, or with "power" the
    measured range), and solves again from there, until the slope settles. With "auto" and
    "power" the uniform model is kept unless the first estimate, at the uniform fit, passes the
    likelihood-ratio test.
    """
    links = problem.links
    covariate = "power" if opts.shadowing == "power" else "distance"
    separate = opts.bidirectional == "separate"
    p, r, beta = problem, result, 0.0
    for round_ in range(SLOPE_ROUNDS):
        z = _log_ranges(p, r, covariate)
        est = _slope_at(p, r, z)
        if round_ == 0 and opts.shadowing != "distance" and not est.significant:
            # The test against the uniform model is made at the uniform fit: after a round of
            # reweighting the fit has adapted to the slope and its statistic is inflated.
            return problem, result, 0.0
        if abs(est.beta - beta) < SLOPE_TOLERANCE:
            break
        beta = est.beta
        scale = shadowing.static_scale(z, beta)
        sigma = solver.rss_sigma(links, calibration.sigma_db, separate_pairs=separate, static_scale=scale)
        p = replace(p, sigma=sigma)
        r = solver.levenberg_marquardt(
            p, r.positions, max_iterations=opts.max_iterations, state=solver.result_state(p, r)
        )
    if beta == 0.0:
        return problem, result, 0.0
    return p, r, beta


def _walls_again(
    problem: solver.Problem,
    result: solver.BatchResult,
    layouts: Sequence[FloatArray],
    opts: LocateOptions,
    sign: float,
) -> tuple[solver.Problem, solver.BatchResult]:
    """The walls' stage (``walls.fit``) again, on the model the offsets' test left without them.

    The excess-loss mixture was tested and fitted on the residuals of the model with offsets,
    which absorb the walls where a sensor's links are blocked alike (a sensor behind walls looks
    deaf): its test is made again on the Huber fit of the model kept, from the solution kept
    (issue 12, the hall: seed 1's mixture is found only there; docs/benchmarks.md). Unchanged when
    that fit has no mixture and the test keeps none."""
    huber = replace(problem, excess=None)
    start = result
    if problem.excess is not None:
        start = solver.levenberg_marquardt(huber, result.positions, max_iterations=opts.max_iterations)
    p, r, _ = walls.fit(
        huber, start, layouts, mode=opts.excess_loss, sign=sign, max_iterations=opts.max_iterations
    )
    return p, r


def _keep_significant_offsets(
    problem: solver.Problem,
    result: solver.BatchResult,
    opts: LocateOptions,
    layouts: Sequence[FloatArray] = (),
    measured: float | None = None,
    option_sigma: float | None = None,
    seen: list[FloatArray] | None = None,
) -> tuple[solver.Problem, solver.BatchResult]:
    """Keep the offsets only when they explain the data significantly better (likelihood ratio);
    with a prior std the pairs' directions ``measured`` (``offset_prior``: ``problem`` and
    ``result`` are solved under it), only when the active nodes' fitted ``t_i + r_i`` are
    consistent with it (``offsets.consistent``), and then under the option's prior
    (``option_sigma``, the readings' unit) again.

    Without offsets the model has k fewer unknowns (``offsets.identifiable``); the test is
    ``offsets.significant``. Unbiased networks then keep the efficiency of the smaller model; a real
    office keeps its offsets (docs/benchmarks.md).

    The consistency is a veto, not the prior: offsets that absorb walls or a fold pull out of the
    narrow prior the directions measure (the walled hall: ``n MAD² / (2 sigma²)`` 588-1309
    against 136), while the radios' own offsets stay in it, also a gain that moves ``t_i`` and
    ``r_i`` alike and so is not in the directions' spread (an antenna's: 5-25 against 51 in
    ``benchmarks.reciprocal_gains``). Such a gain is shrunk away by that prior (13-37 % worse
    there: docs/benchmarks.md, "The consistency as a veto"), so offsets the directions do not
    contradict are solved again under the option's prior (from that solution and from every start
    in ``layouts``, the lowest cost), and tested.

    The model without offsets is solved from the offsets' solution (under the directions' prior
    when they measured one) and from every start in ``layouts``, and its lowest cost is both the
    test's and the result: started only from the offsets' solution it can stay in that solution's
    basin (the 28-node ring of utah-rti28: 3.53 m aligned RMSE there, 1.48 m at a lower cost from
    the multi-start's own starts).
    """
    plain = replace(problem, offsets=False)
    # The plain model starts from the first offsets solution (not the one under the option's
    # prior: utah-rti28 anchored 1.49 m from there against 1.48 m) and the multi-start's layouts.
    first_positions = result.positions
    vetoed = measured is not None and not offsets.consistent(_active_totals(problem, result), measured)
    if measured is not None and option_sigma is not None and not vetoed:
        wide = replace(problem, offset_sigma_db=option_sigma)
        again = solver.levenberg_marquardt(
            wide,
            result.positions,
            max_iterations=opts.max_iterations,
            state=solver.result_state(wide, result),
        )
        again = solver.lowest_cost(wide, again, layouts, max_iterations=opts.max_iterations)
        if math.isfinite(again.cost):
            problem, result = wide, again
    without = solver.levenberg_marquardt(plain, first_positions, max_iterations=opts.max_iterations)
    without = solver.lowest_cost(plain, without, layouts, max_iterations=opts.max_iterations)
    if searches(opts):
        active = np.flatnonzero(plain.links.degree() > 0)
        without = search.relocate(
            plain, without, active=active, max_iterations=opts.max_iterations, seen=seen
        ).result
    k = offsets.identifiable(problem.n_nodes, bool(problem.links.symmetric.all()))
    if not vetoed and offsets.significant(result.cost, without.cost, k):
        return problem, result
    return plain, without


def _active_totals(problem: solver.Problem, result: solver.BatchResult) -> FloatArray:
    """``t_i + r_i`` of the nodes with links."""
    active = problem.links.degree() > 0
    return np.asarray((result.tx_offset + result.rx_offset)[active], dtype=np.float64)


def with_start(opts: LocateOptions, start: str) -> LocateOptions:
    """A copy of the options with another start (used by benchmarks and tests)."""
    return replace(opts, start=start)  # type: ignore[arg-type]
