"""Why snapd's batch solve is behind GTSAM with anchors: a search problem or a model problem?

    python -m benchmarks.anchored_gap [--seeds K] [--lab-seeds K] [--boot B] [--only NAME ...]

For each data set and frame (anchor-free: RMSE after the best rigid alignment; anchored: four
corner sensors as anchors, absolute RMSE of the others), snapd's ``locate`` fit with the ml solve
alone (``blend="off"``: the diagnostics below ask about the RSS likelihood's own minimum, which
the default's midpoint with the ranges solve is not) beside GTSAM's answer, and three diagnostics:

- search or model: snapd's own final problem (the same offsets, shadowing slope, sigma per link
  and anchors) re-solved by Levenberg-Marquardt from GTSAM's layout and from the true layout.
  When either ends at a lower cost than snapd's answer and nearer the truth, the multi-start
  missed a better minimum (search); when both end at a higher cost, or at the same answer, the
  objective itself prefers snapd's layout (model);
- scale: the factor of the best similarity map from the estimate onto the truth (the scored
  sensors), below 1 when the estimate is too large, and the RMSE after that map: how much of the
  error is the layout's size alone;
- the estimator's own bias: the same scale factor for ``--boot`` parametric bootstrap replicates
  (RSSI drawn from snapd's fitted model at its answer, each link's fitted std, seeded),
  re-solved from the answer. A replicate scale near 1 while the truth's is not says the data depart
  from the model; a bootstrap bias correction cannot remove that;
- ``debias``: the RMSE of ``locate`` with ``LocateOptions(debias="scale")`` (``batch.debias``:
  the layout shrunk by its own replicates' scale, 16 replicates seeded by the options' seed).

Data sets: the suite's (``benchmarks.suite``: patwari44, utah-rti28, the simulated departures
from the model, ``--seeds`` each) against GTSAM LM (range factors, sigma proportional to d, from
classical MDS), and lab-2g4's multi-channel networks (``benchmarks.channels_locate``,
``--lab-seeds``) against GTSAM LM + Huber on the channel-combined means, as those benchmarks
score them. Needs the ``bench`` extra (gtsam, scikit-learn).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from benchmarks import bench_extra
from benchmarks import channels_locate as lab
from benchmarks.peers import gtsam_lm, pair_ranges
from benchmarks.suite import KINDS, real_sets, simulated
from snapd.domain import Sample
from snapd.estimator import Calibration, LocateOptions, Measurements, fit_calibration
from snapd.estimator.batch import pipeline, solver
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.model import FloatArray, predict_rssi
from snapd.estimator.starts import classical_mds
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples

BOOT_SEED = 20261225


@dataclass(frozen=True, slots=True)
class Case:
    name: str
    samples: list[Sample]
    calibration: Calibration
    truth: dict[int, tuple[float, float]]
    corners: tuple[int, ...]
    huber: bool  # the GTSAM peer of the benchmark the case comes from
    combined: bool  # channel-combined means (channels_locate) or eq. 1 per pair (suite)


def cases(seeds: int, lab_seeds: int) -> Iterator[Case]:
    for ds in real_sets():
        yield Case(ds.name, ds.samples, ds.calibration, ds.truth, ds.corners, False, False)
    for kind in KINDS:
        for seed in range(1, seeds + 1):
            ds = simulated(kind, seed)
            yield Case(ds.name, ds.samples, ds.calibration, ds.truth, ds.corners, False, False)
    sc = load_scenario(lab.SCENARIO)
    channels = sc.channels[:8]
    truth = {n.id: (n.x, n.y) for n in sc.nodes}
    for seed in range(1, lab_seeds + 1):
        samples = round_samples(sc, polls=1, seed=seed, channels=channels)
        session = round_samples(sc, polls=1, seed=lab.CALIBRATION_SEED + seed, channels=channels)
        cal = fit_calibration(session, truth).calibration
        corners = tuple(lab.anchor_ids(truth, sc.area))
        yield Case(f"lab-2g4 #{seed}", samples, cal, truth, corners, True, True)


def similarity(est: FloatArray, truth: FloatArray) -> tuple[float, float]:
    """(scale, RMSE) of the best similarity map (rotation, reflection, scale, shift) of ``est`` onto ``truth``."""
    a0, b0 = est - est.mean(axis=0), truth - truth.mean(axis=0)
    u, s, vt = np.linalg.svd(a0.T @ b0)
    scale = float(s.sum() / np.sum(a0 * a0))
    mapped = scale * (a0 @ (u @ vt)) + truth.mean(axis=0)
    return scale, float(np.sqrt(np.mean(np.sum((mapped - truth) ** 2, axis=1))))


def _resolve(problem: solver.Problem, result: solver.BatchResult, xy: FloatArray) -> solver.BatchResult:
    """``problem`` solved from the layout ``xy`` (offsets started at the answer's)."""
    state = xy.reshape(-1)
    if problem.offsets:
        state = np.concatenate([state, result.tx_offset, result.rx_offset])
    return solver.levenberg_marquardt(problem, xy, max_iterations=200, state=state)


def bootstrap_scale(fit: pipeline.Fit, scored: list[int], replicates: int, seed: int) -> float:
    """Mean similarity scale of parametric bootstrap re-solves against snapd's own answer."""
    p, r = fit.problem, fit.result
    t, rx = (r.tx_offset, r.rx_offset) if p.offsets else (None, None)
    predicted = predict_rssi(r.positions, p.links, p.channel, t, rx)
    rng = np.random.default_rng(seed)
    scales = []
    for _ in range(replicates):
        links = replace(p.links, mean=predicted + rng.normal(0.0, 1.0, predicted.shape) * p.sigma)
        out = _resolve(replace(p, links=links), r, r.positions)
        scales.append(similarity(out.positions[scored], r.positions[scored])[0])
    return float(np.mean(scales))


def diagnose(case: Case, anchored: bool, replicates: int) -> dict[str, float | str]:
    ids = sorted(case.truth)
    T = np.array([case.truth[i] for i in ids])
    meas = Measurements.from_samples(case.samples, case.calibration)
    if [int(k) for k in meas.node_ids] != ids:
        raise ValueError("a sensor without samples")
    anchors = {i: case.truth[i] for i in case.corners} if anchored else {}
    scored = [k for k, i in enumerate(ids) if i not in anchors]

    def rmse(xy: FloatArray) -> float:
        if anchored:
            return float(np.sqrt(np.mean(np.sum((xy[scored] - T[scored]) ** 2, axis=1))))
        return aligned_rmse(xy, T)

    if case.combined:
        D, sigma = lab.combined_ranges(case.samples, ids, case.calibration)
    else:
        D, sigma = pair_ranges(case.samples, ids, case.calibration)
    index = {i: k for k, i in enumerate(ids)}
    g = gtsam_lm(
        D,
        sigma,
        classical_mds(D),
        huber=case.huber,
        anchors={index[i]: xy for i, xy in anchors.items()} or None,
    )
    fit = pipeline.fit(meas, case.calibration, anchors, LocateOptions(covariance=False, blend="off"))
    mine = fit.result
    from_g = _resolve(fit.problem, mine, g)
    from_t = _resolve(fit.problem, mine, T)
    tol = 1e-6 * max(1.0, abs(mine.cost))
    better = [
        o for o in (from_g, from_t) if o.cost < mine.cost - tol and rmse(o.positions) < rmse(mine.positions)
    ]
    s_snapd, sim_snapd = similarity(mine.positions[scored], T[scored])
    s_g, sim_g = similarity(g[scored], T[scored])
    return {
        "snapd": rmse(mine.positions),
        "cost": mine.cost,
        "gtsam": rmse(g),
        "from_g": rmse(from_g.positions),
        "cost_g": from_g.cost,
        "from_t": rmse(from_t.positions),
        "cost_t": from_t.cost,
        "verdict": "search" if better else "model",
        "scale": s_snapd,
        "sim": sim_snapd,
        "scale_g": s_g,
        "sim_g": sim_g,
        "boot": bootstrap_scale(fit, scored, replicates, BOOT_SEED) if replicates else math.nan,
        "debias": rmse(
            pipeline.fit(
                meas, case.calibration, anchors, LocateOptions(covariance=False, blend="off", debias="scale")
            ).result.positions
        ),
    }


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=3, help="draws per simulated channel (default 3)")
    parser.add_argument("--lab-seeds", type=int, default=20, help="lab-2g4 networks (default 20)")
    parser.add_argument("--boot", type=int, default=6, help="bootstrap replicates (default 6, 0: none)")
    parser.add_argument("--only", nargs="+", help="data sets whose name starts with one of these")
    args = parser.parse_args(argv)
    if bench_extra.missing("gtsam"):
        return 0
    print(
        f"{'data set':18s} {'frame':5s} | {'snapd':>5s} {'cost':>7s} {'GTSAM':>5s} | {'from GTSAM':>10s} {'cost':>7s}"
        f" {'from truth':>10s} {'cost':>7s} {'verdict':>7s} | {'scale':>5s} {'sim':>5s} {'GTSAM':>5s} {'sim':>5s}"
        f" | {'boot':>5s} {'debias':>6s}"
    )
    counts: dict[str, int] = {}
    sums: dict[str, list[float]] = {}
    for case in cases(args.seeds, args.lab_seeds):
        if args.only and not any(case.name.startswith(o) for o in args.only):
            continue
        for anchored in (False, True):
            r = diagnose(case, anchored, args.boot)
            frame = "anch" if anchored else "free"
            key = f"{frame} {r['verdict']}"
            counts[key] = counts.get(key, 0) + 1
            group = f"{frame} {case.name.split(' #')[0]}"
            for column in ("snapd", "gtsam", "debias"):
                sums.setdefault(f"{group}|{column}", []).append(float(r[column]))
            print(
                f"{case.name:18s} {frame:5s} | {r['snapd']:5.2f} {r['cost']:7.2f} {r['gtsam']:5.2f} |"
                f" {r['from_g']:10.2f} {r['cost_g']:7.2f} {r['from_t']:10.2f} {r['cost_t']:7.2f} {r['verdict']:>7s} |"
                f" {r['scale']:5.3f} {r['sim']:5.2f} {r['scale_g']:5.3f} {r['sim_g']:5.2f} | {r['boot']:5.3f} {r['debias']:6.2f}",
                flush=True,
            )
    print("verdicts: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for group in sorted({k.split("|")[0] for k in sums}):
        mine, peer, debiased = (np.array(sums[f"{group}|{c}"]) for c in ("snapd", "gtsam", "debias"))
        print(
            f"mean {group:22s} snapd {mine.mean():.3f} GTSAM {peer.mean():.3f} debias {debiased.mean():.3f}"
            f" (better {int((debiased < mine - 1e-3).sum())}, worse {int((debiased > mine + 1e-3).sum())}"
            f" of {mine.size})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
