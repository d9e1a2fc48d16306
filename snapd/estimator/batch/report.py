"""From a solve to ``Positions``: the reported frame, covariances, bounds and trust flags."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from snapd.domain import NodeFlag
from snapd.estimator import trust, uncertainty
from snapd.estimator.batch import blend, mixture, resampling
from snapd.estimator.batch.pipeline import Fit
from snapd.estimator.batch.solver import BatchResult
from snapd.estimator.calibration import units_per_db
from snapd.estimator.coordinates import RigidMap, axis_frame, frame_nodes, relative_frame
from snapd.estimator.model import FloatArray, IntArray, Measurements, link_model
from snapd.estimator.options import LocateOptions
from snapd.estimator.results import Ellipse, NodePosition, Positions

# The per-node bound needs a dense pseudo-inverse: up to this many nodes (its cost grows as n³:
# docs/benchmarks.md); above, crb_m is left out.
BOUND_LIMIT = 1000


def _frame(
    fit: Fit, meas: Measurements, pos: FloatArray
) -> tuple[RigidMap, tuple[int, int, int | None] | None]:
    if fit.absolute:
        return RigidMap(R=np.eye(2), t=np.zeros(2)), None
    deg = fit.problem.links.degree()
    try:
        trio = frame_nodes(meas.node_ids, deg)
    except ValueError:
        return RigidMap(R=np.eye(2), t=np.zeros(2)), None
    return relative_frame(pos, *trio), trio


def _components(fit: Fit) -> IntArray:
    links = fit.problem.links
    n = links.n_nodes
    G = sp.coo_matrix((np.ones(links.size), (links.tx, links.rx)), shape=(n, n))
    _, labels = csgraph.connected_components(G, directed=False)
    return np.asarray(labels, dtype=np.intp)


def build(meas: Measurements, fit: Fit, opts: LocateOptions) -> Positions:
    """Positions in the reported frame with covariances, ellipses, bounds and flags."""
    res = fit.result
    n = meas.n_nodes
    active = fit.active
    pos = res.positions.copy()
    inactive = np.setdiff1d(np.arange(n), active)
    if active.shape[0]:
        pos[inactive] = pos[active].mean(axis=0)
    rigid, trio = _frame(fit, meas, pos)
    out_pos = rigid.apply(pos)
    if trio is not None:
        # Exactly what the frame says, not 1e-16 off it.
        out_pos[trio[0]] = 0.0
        out_pos[trio[1], 1] = 0.0
    info: dict[str, Any] = {}
    flags = _geometry_flags(fit, pos, trio, inactive, opts.seed, info)
    e_rss, bad_links = _residual_flags(fit, pos, flags)
    covs, cov_method, offset_std, p_mirror = _reported_covariances(fit, rigid, trio, out_pos, opts, info)
    per_db = units_per_db(meas.unit)  # offsets are solved in the readings' unit, reported in dB
    _offset_and_covariance_flags(fit, out_pos, covs, cov_method, offset_std, inactive, flags, per_db)
    bounds = _bounds(fit, active) if opts.covariance else None
    nodes = _nodes(meas, fit, opts, out_pos, covs, cov_method, bounds, e_rss, p_mirror, flags)
    info.update(_solve_info(meas, fit, opts, cov_method, e_rss, bad_links))
    if trio is not None:
        info["frame_nodes"] = [int(meas.node_ids[k]) for k in trio if k is not None]
    if bounds is not None:
        finite = bounds[active][np.isfinite(bounds[active])]
        if finite.size:
            info["crb_rms_m"] = float(np.sqrt((finite**2).mean()))
    frame: Literal["relative", "absolute"] = "absolute" if fit.absolute else "relative"
    return Positions(frame=frame, nodes=tuple(nodes), info=info)


def _geometry_flags(
    fit: Fit,
    pos: FloatArray,
    trio: tuple[int, int, int | None] | None,
    inactive: IntArray,
    seed: int,
    info: dict[str, Any],
) -> list[list[NodeFlag]]:
    """What the network's shape leaves unfixed: no links, fewer than three, outside the frame's
    connected part, not rigid (exact rank at a generic realization, small networks only)."""
    links = fit.problem.links
    active = fit.active
    degree = links.degree()
    flags: list[list[NodeFlag]] = [[] for _ in range(links.n_nodes)]
    for k in inactive:
        flags[k].append(NodeFlag.NO_LINKS)
    for k in active:
        if degree[k] < 3:
            flags[k].append(NodeFlag.TOO_FEW_LINKS)
    # Nodes outside the frame's (or the anchors') connected part have no relation to it.
    labels = _components(fit)
    ref = trio[0] if trio is not None else (int(fit.anchor_idx[0]) if fit.anchor_idx.size else None)
    if ref is not None:
        for k in active:
            if labels[k] != labels[ref]:
                flags[k].append(NodeFlag.DISCONNECTED)
    if active.shape[0] <= trust.RIGIDITY_RANK_LIMIT and active.shape[0] >= 3:
        rank, moving = trust.non_rigid_nodes(pos, links.tx, links.rx, active, seed=seed)
        info["rigidity_rank"] = rank
        info["rigid"] = bool(rank == 2 * active.shape[0] - 3)
        for k in moving:
            if NodeFlag.TOO_FEW_LINKS not in flags[k] and NodeFlag.DISCONNECTED not in flags[k]:
                flags[k].append(NodeFlag.NOT_RIGID)
    return flags


def _residual_flags(fit: Fit, pos: FloatArray, flags: list[list[NodeFlag]]) -> tuple[FloatArray, IntArray]:
    """Flip ambiguity and outliers from the RSS-domain residuals (whatever the solver's domain);
    returns the whitened residuals and the outlier links."""
    p, res = fit.problem, fit.result
    links = p.links
    degree = links.degree()
    t_off, r_off = (res.tx_offset, res.rx_offset) if p.offsets else (None, None)
    e_rss = link_model(pos, links, p.channel, t_off, r_off).residual(links.mean) / p.sigma
    mirrorable = trust.flip_ambiguous_nodes(pos, links, e_rss, p.channel.a / p.sigma)
    for k in fit.active:
        if degree[k] >= 3 and not flags[k] and mirrorable[k]:
            flags[k].append(NodeFlag.FLIP_AMBIGUOUS)
    for k in trust.outlier_nodes(links, e_rss):
        flags[k].append(NodeFlag.OUTLIER)
    return e_rss, np.asarray(trust.outlier_links(e_rss), dtype=np.intp)


def _reported_covariances(
    fit: Fit,
    rigid: RigidMap,
    trio: tuple[int, int, int | None] | None,
    out_pos: FloatArray,
    opts: LocateOptions,
    info: dict[str, Any],
) -> tuple[FloatArray, str, FloatArray, float]:
    """Per-node 2x2 covariances in the reported frame: the information's, scaled by the residual
    variance factor and (small networks) the bootstrap's inflation; with the offsets' conditional
    std (inf without) and the probability that the frame's reflection is wrong."""
    p, res, active = fit.problem, fit.result, fit.active
    n = p.n_nodes
    covs = np.zeros((n, 2, 2))
    offset_std = np.full(n, np.inf)
    p_mirror = 0.0
    if not (opts.covariance and active.shape[0] >= 2):
        return covs, "none", offset_std, p_mirror
    covs, cov_method = _covariances(fit, rigid, trio, active)
    unknowns = _unknowns(fit, active)
    scale = uncertainty.covariance_scale(res.residuals, p.huber_k, unknowns=unknowns)
    covs *= scale
    info["covariance_scale"] = scale
    # Degrees of freedom of the estimated factors, per node: the residual variance factor's, and
    # the bootstrap's where it runs.
    dof = np.full(n, float(res.residuals.shape[0] - unknowns))
    if active.shape[0] <= resampling.BOOTSTRAP_LIMIT:
        inflated = resampling.inflation(p, res, covs, rigid, trio, active, unknowns=unknowns, seed=opts.seed)
        covs *= inflated.factors[:, None, None]
        info["bootstrap_inflation_max"] = float(inflated.factors.max())
        # The replicates' tail over chi²_2's at the 95 % quantile (``resampling.calibrated``).
        info["bootstrap_tail"] = inflated.tail
        dof = np.array([uncertainty.combined_dof(d, b) for d, b in zip(dof, inflated.dof, strict=True)])
    if fit.optima is not None:
        # The mixture's covariance: within the optimum (above) plus the spread between optima.
        covs += _spread(fit.optima, rigid, trio)
    if trio is not None and trio[2] is not None:
        third = trio[2]
        p_mirror = uncertainty.reflection_probability(float(out_pos[third, 1]), float(covs[third, 1, 1]))
        info["reflection_p"] = p_mirror
    # The factors are estimates: the 95 % region of an estimated covariance is the F quantile's,
    # folded into the reported covariance so that its chi²_2 ellipse is that region.
    region = np.array([uncertainty.region_factor(d) for d in dof])
    covs *= region[:, None, None]
    info["region_factor_max"] = float(region[active].max())
    if fit.blend_offset is not None:
        # The midpoint of two solves: their spread about it, in the reported (anchors') frame.
        covs += blend.between(fit.blend_offset)
    if p.offsets:
        diag = res.information.diagonal()[2 * n :]
        # Conditional std of each offset (positions held): a lower bound, fine for a z-test.
        std_t = 1.0 / np.sqrt(np.maximum(diag[:n], 1e-300))
        offset_std = std_t / math.sqrt(2.0)
    return covs, cov_method, offset_std, p_mirror


def _spread(mix: mixture.Mixture, rigid: RigidMap, trio: tuple[int, int, int | None] | None) -> FloatArray:
    """(n, 2, 2) the spread between the averaged optima in the reported frame: each optimum in
    the frame's gauge (its first sensor at the origin, its second on the x axis, as the
    covariances), the reflection the one of the aligned optima."""
    places = np.stack([rigid.apply(xy) for xy in mix.positions])
    if trio is not None:
        places = np.stack([axis_frame(xy, trio[0], trio[1]).apply(xy) for xy in places])
    return mixture.Mixture(places, mix.costs, mix.weights).spread()


def _offset_and_covariance_flags(
    fit: Fit,
    out_pos: FloatArray,
    covs: FloatArray,
    cov_method: str,
    offset_std: FloatArray,
    inactive: IntArray,
    flags: list[list[NodeFlag]],
    per_db: float = 1.0,
) -> None:
    """``biased`` where an offset is significant (in dB: ``per_db`` readings' units per dB); a
    variance beyond (100 x the network's extent)² is a direction the data do not fix
    (``not_rigid``, and that variance reported)."""
    p, res, active = fit.problem, fit.result, fit.active
    is_active = np.zeros(p.n_nodes, dtype=bool)
    is_active[active] = True
    found: set[int] = set()
    if p.offsets:
        total_db = (res.tx_offset + res.rx_offset) / per_db
        found.update(trust.biased_nodes(total_db, offset_std / abs(per_db)).tolist())
    if p.offsets and not p.links.symmetric.all() and np.isfinite(offset_std).any():
        found.update(_one_sided_biases(res, p.n_nodes, per_db))
    if fit.diagnostic is not None and cov_method != "none":
        found.update(_one_sided_biases(fit.diagnostic[1], p.n_nodes, per_db, total=True))
    apart = fit.diagnostic[0].links if fit.diagnostic is not None else p.links
    if (p.offsets or fit.diagnostic is not None) and cov_method != "none" and not apart.symmetric.all():
        # Transmit against receive, from the two directions' difference (no layout, no shadowing).
        u, u_std = trust.asymmetry(apart)
        ok = np.isfinite(u) & np.isfinite(u_std)
        u_db, std_db = np.where(ok, u, 0.0) / per_db, np.where(ok, u_std, np.inf) / abs(per_db)
        # ... and only where the reported offsets show it too (the flag's reason names them).
        src = fit.diagnostic[1] if fit.diagnostic is not None else res
        shown = np.abs(src.tx_offset - src.rx_offset) / abs(per_db) >= trust.BIASED_MIN_DB
        found.update(k for k in trust.biased_nodes(u_db, std_db).tolist() if shown[k])
    for k in sorted(found):
        if is_active[k]:
            flags[k].append(NodeFlag.BIASED)
    extent = float(np.ptp(out_pos[active], axis=0).max()) if active.shape[0] > 1 else 1.0
    big = max(extent, 1.0) ** 2
    for k in active:
        if not np.all(np.isfinite(covs[k])) or covs[k].trace() > 1e4 * big:
            covs[k] = np.eye(2) * 1e4 * big
            if cov_method != "none" and not flags[k]:
                flags[k].append(NodeFlag.NOT_RIGID)
    for k in inactive:
        covs[k] = np.eye(2) * 1e4 * big


def _one_sided_biases(res: BatchResult, n: int, per_db: float, *, total: bool = False) -> list[int]:
    """Nodes whose transmit or receive offset alone (or with ``total`` their sum) is a bias, each
    against its own std (``_offset_stds``), in dB: a hot transmitter or a deaf receiver."""
    stds = _offset_stds(res.information, n)
    values = [res.tx_offset, res.rx_offset] + ([res.tx_offset + res.rx_offset] if total else [])
    found: list[int] = []
    for v, std in zip(values, stds, strict=False):
        found += trust.biased_nodes(v / per_db, std / abs(per_db)).tolist()
    return found


def _nodes(
    meas: Measurements,
    fit: Fit,
    opts: LocateOptions,
    out_pos: FloatArray,
    covs: FloatArray,
    cov_method: str,
    bounds: FloatArray | None,
    e_rss: FloatArray,
    p_mirror: float,
    flags: list[list[NodeFlag]],
) -> list[NodePosition]:
    p, res = fit.problem, fit.result
    degree = p.links.degree()
    ss, kcount = trust.node_residuals(p.links, e_rss)
    is_active = np.zeros(meas.n_nodes, dtype=bool)
    is_active[fit.active] = True
    # The offsets come from the solve, or from the offsets model solved for the flag alone.
    source = res if p.offsets else (fit.diagnostic[1] if fit.diagnostic is not None else None)
    separate = source is not None and (opts.bidirectional == "separate" or not p.offsets)
    stds = _offset_stds(source.information, meas.n_nodes) if source is not None else None
    per_db = units_per_db(meas.unit)  # offsets in the readings' unit -> dB (ADC: hotter = fewer counts)
    t_db = source.tx_offset / per_db if source is not None else np.zeros(meas.n_nodes)
    r_db = source.rx_offset / per_db if source is not None else np.zeros(meas.n_nodes)
    if stds is not None:
        stds = (stds[0] / abs(per_db), stds[1] / abs(per_db), stds[2] / abs(per_db))
    nodes: list[NodePosition] = []
    # Every active node's ellipse in one stacked call (the inactive ones get none).
    with_ellipse = cov_method != "none"
    major, minor, angle = uncertainty.ellipses(covs[is_active] if with_ellipse else np.zeros((0, 2, 2)))
    at = (np.cumsum(is_active) - 1).tolist()  # node k's row among the active ones
    # Python floats from the arrays once (the same values; indexing numpy scalars per node costs
    # more than the rest of the loop at 10,000 sensors).
    ids, degrees, pos_l, cov_l = meas.node_ids.tolist(), degree.tolist(), out_pos.tolist(), covs.tolist()
    active_l, major_l, minor_l, angle_l = is_active.tolist(), major.tolist(), minor.tolist(), angle.tolist()
    ss_l, kcount_l = ss.tolist(), kcount.tolist()
    bounds_l = bounds.tolist() if bounds is not None else None
    t_l, r_l = t_db.tolist(), r_db.tolist()
    std_l = (
        [[v if math.isfinite(v) else None for v in a.tolist()] for a in stds] if stds is not None else None
    )
    for k in range(meas.n_nodes):
        ell = None
        if with_ellipse and active_l[k]:
            ell = Ellipse(major_l[at[k]], minor_l[at[k]], angle_l[at[k]])
        mirror = None
        if p_mirror > uncertainty.REFLECTION_P and active_l[k]:
            # The frame's reflection is uncertain: the node's second place, across the x axis.
            mirror = uncertainty.mirror_place(
                out_pos[k, 0], out_pos[k, 1], covs[k], p_mirror, with_ellipse=ell is not None
            )
        localizable = all(f.localizable for f in flags[k])
        if mirror is not None and NodeFlag.FLIP_AMBIGUOUS not in flags[k]:
            # Two places, each fixed by the data: localizable still.
            flags[k].append(NodeFlag.FLIP_AMBIGUOUS)
        (c00, c01), (c10, c11) = cov_l[k]
        bound = bounds_l[k] if bounds_l is not None else math.nan
        nodes.append(
            NodePosition(
                id=ids[k],
                x=pos_l[k][0],
                y=pos_l[k][1],
                cov=((c00, c01), (c10, c11)),
                localizable=localizable,
                flags=tuple(flags[k]),
                ellipse=ell,
                crb_m=bound if math.isfinite(bound) else None,
                offset_db=t_l[k] + r_l[k] if source is not None else None,
                tx_offset_db=t_l[k] if separate else None,
                rx_offset_db=r_l[k] if separate else None,
                residual_rms=math.sqrt(ss_l[k] / kcount_l[k]) if kcount_l[k] else None,
                links=degrees[k],
                offset_std_db=std_l[2][k] if std_l is not None else None,
                tx_offset_std_db=std_l[0][k] if std_l is not None and separate else None,
                rx_offset_std_db=std_l[1][k] if std_l is not None and separate else None,
                mirror=mirror,
            )
        )
    return nodes


def _solve_info(
    meas: Measurements, fit: Fit, opts: LocateOptions, cov_method: str, e_rss: FloatArray, bad_links: IntArray
) -> dict[str, Any]:
    """How the solve went, for the positions JSON's ``info``."""
    p, res = fit.problem, fit.result
    links = p.links
    return {
        "solver": opts.solver,
        "start": fit.start,
        "starts_tried": [{"start": s, "cost": c} for s, c in fit.tried],
        "bidirectional": opts.bidirectional,
        "offsets": p.offsets,
        # The per-node offsets come from the offsets model solved for the ``biased`` flag alone.
        "offsets_diagnostic": fit.diagnostic is not None,
        "shadowing_slope": fit.shadowing_slope,
        "huber_k": p.huber_k,
        # The excess-loss mixture (walls) when kept: the share of blocked links and the mean
        # excess loss in units of each link's std (``snapd.estimator.excess``); None: Huber alone.
        "excess_loss": None if p.excess is None else {"weight": p.excess.weight, "scale": p.excess.scale},
        # ``batch.debias``: the factor the layout's size was shrunk by (1.0: left alone) and the
        # bootstrap replicates' mean scale it came from (None: not measured).
        "size_factor": fit.size_factor,
        "replicate_scale": fit.replicate_scale,
        # ``optima = "mean"``: the optima averaged (count, costs, weights), None: the best alone.
        "optima": None if fit.optima is None else fit.optima.info(),
        # ``batch.blend``: how far (RMS, m) the midpoint with the ranges solve moved the nodes
        # (None: the ml solve alone, e.g. anchor-free).
        "blend_shift_m": None
        if fit.blend_offset is None
        else blend.shift_m(fit.blend_offset, np.setdiff1d(fit.active, fit.anchor_idx)),
        # ``batch.blend``, anchor-free: the ranges solve reported alone (the ml fit's residuals far
        # wider than the calibration's std, ``blend.misfit``: walls).
        "ranges_alone": fit.ranges_alone,
        "cost": res.cost,
        "iterations": res.iterations,
        "converged": res.converged,
        "links": links.size,
        "covariance": cov_method,
        "outlier_links": [
            {
                "tx": int(meas.node_ids[links.tx[i]]),
                "rx": int(meas.node_ids[links.rx[i]]),
                "z": float(e_rss[i]),
            }
            for i in bad_links
        ],
        "duplicates_dropped": meas.duplicates,
        **_calibration_info(fit),
    }


def _calibration_info(fit: Fit) -> dict[str, Any]:
    """Self-calibration's outcome (``calibration_refined``) and the check's warning, if any."""
    ref = fit.calibration
    if ref is None:
        return {}
    out: dict[str, Any] = {"calibration_refined": ref.info()}
    chk = ref.check
    if chk is not None and chk.contradicts:
        said = f"a = {chk.a:.2f} +- {chk.a_std:.2f}"
        if chk.c is not None and chk.c_std is not None:
            said += f", c = {chk.c:.2f} +- {chk.c_std:.2f} dB"
        handed = f"a = {ref.a0:.2f}" + ("" if chk.c is None else f", c = {ref.c0:.2f}")
        done = "refined" if ref.refined else "not refined (calibrate is off or the data do not determine it)"
        out["warnings"] = [f"the data contradict the calibration ({handed}): they say {said}; {done}"]
    return out


def _offset_stds(information: sp.spmatrix, n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each sensor's transmit, receive and total offset std (dB), conditional on the positions
    and the other sensors' offsets (its own 2x2 block of the information: a lower bound)."""
    info = sp.csr_matrix(information)
    k = np.arange(n)
    d_t = np.asarray(info[2 * n + k, 2 * n + k]).ravel()
    d_r = np.asarray(info[3 * n + k, 3 * n + k]).ravel()
    c = np.asarray(info[2 * n + k, 3 * n + k]).ravel()
    det = d_t * d_r - c * c
    with np.errstate(divide="ignore", invalid="ignore"):
        var_t = np.where(det > 0, d_r / det, np.inf)
        var_r = np.where(det > 0, d_t / det, np.inf)
        var_total = np.where(det > 0, (d_t + d_r - 2.0 * c) / det, np.inf)
    return np.sqrt(var_t), np.sqrt(var_r), np.sqrt(np.maximum(var_total, 0.0))


def _unknowns(fit: Fit, active: IntArray) -> int:
    p = fit.problem
    count = 2 * active.shape[0] - (0 if fit.absolute else 3)
    if p.offsets:
        free = p.offset_free if p.offset_free is not None else np.ones(2 * p.n_nodes, dtype=bool)
        count += int(free.sum())
    return int(count)


def _covariances(
    fit: Fit, rigid: RigidMap, trio: tuple[int, int, int | None] | None, active: IntArray
) -> tuple[FloatArray, str]:
    n = fit.problem.n_nodes
    F = uncertainty.schur_positions(fit.result.information, n)
    F = rigid.information(F, n)
    coords = np.stack([2 * active, 2 * active + 1], axis=1).reshape(-1)
    Fa = sp.csr_matrix(F)[coords][:, coords]
    local = {int(k): i for i, k in enumerate(active)}
    fixed: list[int] = []
    if trio is not None:
        first, second = local[trio[0]], local[trio[1]]
        fixed = [2 * first, 2 * first + 1, 2 * second + 1]
    C = uncertainty.node_covariances(Fa, fixed)
    out = np.zeros((n, 2, 2))
    out[active] = C
    return out, "dense" if 2 * active.shape[0] <= uncertainty.DENSE_COV_LIMIT else "sparse"


def _bounds(fit: Fit, active: IntArray) -> FloatArray | None:
    """Per-node Cramér-Rao bound at the estimated layout (known channel, no offsets)."""
    if active.shape[0] > BOUND_LIMIT or active.shape[0] < 3:
        return None
    p = fit.problem
    pos = fit.result.positions
    n = p.n_nodes
    F = uncertainty.fisher_information(pos, p.links.tx, p.links.rx, p.channel.a, p.sigma)
    coords = np.stack([2 * active, 2 * active + 1], axis=1).reshape(-1)
    Fa = sp.csr_matrix(F)[coords][:, coords]
    out = np.full(n, np.nan)
    if fit.absolute and fit.anchor_idx.size >= 3:
        local = {int(k): i for i, k in enumerate(active)}
        fixed = [c for a in fit.anchor_idx for c in (2 * local[int(a)], 2 * local[int(a)] + 1)]
        C = uncertainty.node_covariances(Fa, fixed)
        b = np.sqrt(np.maximum(C[:, 0, 0] + C[:, 1, 1], 0.0))
    else:
        b = uncertainty.relative_bound(Fa, pos[active])
    out[active] = b
    return out
