"""The batch estimator's own figures (issue 4): real data, simulation against an oracle, the paper's
experiments re-created, honest covariances, speed.

    python -m benchmarks.estimator_accuracy [real|sim|paper|coverage|speed|all] [--trials K] [--quick]
        [--sizes N ...] [--misses] [--seed-base BASE]

- real: Patwari's 44-node office (read from ../shared/data/patwari44, skipped when absent):
  anchor-free RMSE after best rigid alignment (with reflection), every start and solver, and with
  the 4 corner devices as anchors (absolute RMSE of the other 40). Paper's calibration.
- sim: static log-normal shadowing (the model holds), 10 to 200 nodes, sigma_dB / n_p 1.0 and
  1.7: median RMSE of ``locate`` (defaults) beside an oracle maximum-likelihood fit (true
  channel, started at the true layout, plain least squares) on the same data, and RMSE / bound.
- paper: 5 sensors in 6 x 7 m and 7 x 14 m, sensor 5 transmitting 6 dB hot, sigma_dB / n_p = 1.0,
  both directions measured (50 samples each): share of sensors within 1 m, ours / oracle's
  (which knows the channel and sensor 5's bias and starts at the truth), and sensor 5's bias found.
- coverage: how often the 95 % region (the ellipse, and the mirror place's ellipse when the frame's
  reflection is uncertain) holds the true position, in the reported frame, with its
  binomial standard error over nodes and the (larger, honest) one clustered by trial. With
  ``--misses``, each relative-frame trial that misses a sensor is printed: the frame's
  reflection_p, each miss's squared Mahalanobis distance to its estimate (5.99 is the 95 % edge)
  and the plain least-squares cost of the estimate beside the oracle's (started at the truth): an
  oracle cost below the estimate's means the starts missed the better optimum.
- speed: sparse networks (degree about 12), N = 2000 and 10,000: positions, then covariances.
"""

from __future__ import annotations

import argparse
import math
import resource
import time
from collections.abc import Callable

import numpy as np

from benchmarks.shared_data import PATWARI44
from snapd.estimator import Calibration, LocateOptions, Measurements, Positions, locate
from snapd.estimator.batch import solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import aligned_rmse, relative_frame
from snapd.estimator.model import link_channel
from snapd.estimator.synthetic import random_layout, simulate
from snapd.estimator.uncertainty import (
    REFLECTION_P,
    covers,
    fisher_information,
    relative_bound,
)

DATA = PATWARI44
CORNERS = (1, 11, 36, 44)
PAPER = Calibration(unit="dbm", a=-23.0, b=1.0, c=-37.69, sigma_db=3.92)


def _xy(p: Positions) -> np.ndarray:
    return np.array([[n.x, n.y] for n in p.nodes])


def real(_: argparse.Namespace) -> None:
    if not (DATA / "measurements.csv").exists():
        print(f"real: skipped ({DATA} not found)")
        return
    from snapd.formats import read_measurements_csv, read_positions_csv

    samples = read_measurements_csv(DATA / "measurements.csv")
    truth = read_positions_csv(DATA / "positions.csv")
    meas = Measurements.from_samples(samples, PAPER)
    T = np.array([truth[int(k)] for k in meas.node_ids])
    print("real: Patwari 44 nodes, paper's calibration (n_p 2.3, P0 -37.69 dBm, sigma 3.92 dB)")
    print(f"  {'method':54s} {'RMSE m':>7s} {'time s':>7s}")
    runs: list[tuple[str, LocateOptions]] = [
        ("snapd default (multi-start, ML RSS, Huber, offsets, slope)", LocateOptions()),
        ("default, uniform shadowing (no slope)", LocateOptions(shadowing="uniform")),
        ("default, shadowing slope on the received power", LocateOptions(shadowing="power")),
        ("ML RSS, Huber, no offsets", LocateOptions(offsets="off")),
        ("ML RSS, plain least squares, no offsets", LocateOptions(offsets="off", huber_k=None)),
        ("ranges, sigma proportional to d, Huber", LocateOptions(solver="ranges")),
        (
            "paper: trilateration + Gauss-Newton (R = sigma^2 I)",
            LocateOptions(start="trilateration", solver="gauss-newton"),
        ),
        ("trilateration start + ML RSS", LocateOptions(start="trilateration")),
        ("MDS start + ML RSS", LocateOptions(start="mds")),
        ("SMACOF start + ML RSS", LocateOptions(start="smacof")),
    ]
    for label, opts in runs:
        t0 = time.perf_counter()
        p = locate(meas, PAPER, options=opts)
        dt = time.perf_counter() - t0
        print(f"  {label:54s} {aligned_rmse(_xy(p), T):7.3f} {dt:7.2f}")
    p = locate(meas, PAPER)
    print(f"  default's shadowing slope: {p.info['shadowing_slope']:.3f}")
    print(f"  relative Cramer-Rao bound at the estimate: {p.info.get('crb_rms_m', float('nan')):.3f} m")
    F = fisher_information(
        T, *_pairs(meas.n_nodes), np.full(meas.n_nodes * (meas.n_nodes - 1) // 2, PAPER.a), PAPER.sigma_db
    )
    b = relative_bound(F)
    print(f"  relative Cramer-Rao bound at the truth: {math.sqrt(float((b**2).mean())):.3f} m")
    anchors = {k: truth[k] for k in CORNERS}
    for label, opts in (
        ("default", LocateOptions()),
        ("uniform shadowing", LocateOptions(shadowing="uniform")),
        ("slope on the received power", LocateOptions(shadowing="power")),
        ("ranges, plain least squares", LocateOptions(solver="ranges", huber_k=None)),
    ):
        t0 = time.perf_counter()
        p = locate(meas, PAPER, anchors=anchors, options=opts)
        dt = time.perf_counter() - t0
        others = [n for n in p.nodes if n.id not in anchors]
        err = np.array([[n.x - truth[n.id][0], n.y - truth[n.id][1]] for n in others])
        print(
            f"  anchors {CORNERS} as priors, {label}: absolute RMSE of the other 40 "
            f"{math.sqrt(float((err**2).sum(axis=1).mean())):.3f} m ({dt:.2f} s), bound {p.info.get('crb_rms_m', 0):.3f} m"
        )


def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    i, j = np.triu_indices(n, 1)
    return i.astype(np.intp), j.astype(np.intp)


def oracle(
    meas: Measurements, cal: Calibration, truth: np.ndarray, tx_offset: np.ndarray | None = None
) -> np.ndarray:
    """Maximum likelihood with the true channel (and offsets, when given), started at the truth."""
    links = links_for(meas, "separate" if tx_offset is not None else "average")
    ch = link_channel(links, cal, meas.node_ids)
    if tx_offset is not None:
        ch = type(ch)(a=ch.a, c=ch.c + tx_offset[links.tx])
    sigma = solver.rss_sigma(links, cal.sigma_db, separate_pairs=tx_offset is not None)
    p = solver.Problem(links, ch, sigma, huber_k=None)
    return solver.levenberg_marquardt(p, truth, max_iterations=200).positions


def _sim_case(n: int, ratio: float, seed: int) -> tuple[np.ndarray, Measurements, Calibration, int | None]:
    rng = np.random.default_rng(seed)
    spacing = 3.0
    truth = random_layout(n, spacing * math.sqrt(n), rng)
    n_p = 2.3
    cal = Calibration(a=-10 * n_p, c=-37.7, sigma_db=ratio * n_p)
    # All pairs up to 50 nodes; beyond, pairs within a range giving a degree of about 20.
    max_range = None if n <= 50 else spacing * math.sqrt(20.0 / math.pi) * 1.1
    meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng, max_range_m=max_range)
    return truth, meas, cal, None


def _ls_cost(meas: Measurements, cal: Calibration, positions: np.ndarray) -> float:
    """The oracle's objective (plain least squares, true channel, no offsets) at ``positions``."""
    links = links_for(meas, "average")
    p = solver.Problem(
        links, link_channel(links, cal, meas.node_ids), solver.rss_sigma(links, cal.sigma_db), huber_k=None
    )
    return solver.total_cost(p, solver.initial_state(p, positions))


def sim(args: argparse.Namespace) -> None:
    sizes = args.sizes or ((10, 30, 100) if args.quick else (10, 30, 100, 200))
    print("sim: static log-normal shadowing; median aligned RMSE over trials (m)")
    print("  LS fit: snapd's starts with the oracle's objective (plain least squares, offsets off);")
    print("  LS <= oracle: trials where that fit ends at a cost no higher than the oracle's")
    print(
        f"  {'N':>4s} {'sigma/n_p':>9s} {'trials':>6s} {'snapd':>7s} {'oracle':>7s} {'ratio':>6s}"
        f" {'snapd/bound':>11s} {'oracle/bound':>12s} {'LS fit':>7s} {'LS <= oracle':>12s}"
    )
    plain = LocateOptions(covariance=False, huber_k=None, offsets="off")
    for n in sizes:
        for ratio in (1.0, 1.7):
            trials = max(3, args.trials if n <= 30 else args.trials // (4 if n <= 100 else 8))
            ours, orc, bnd, ls = [], [], [], []
            lower = 0
            for t in range(trials):
                truth, meas, cal, _ = _sim_case(n, ratio, 1000 * n + t)
                p = locate(meas, cal, options=LocateOptions(covariance=False))
                ours.append(aligned_rmse(_xy(p), truth))
                o = oracle(meas, cal, truth)
                orc.append(aligned_rmse(o, truth))
                q = _xy(locate(meas, cal, options=plain))
                ls.append(aligned_rmse(q, truth))
                lower += int(_ls_cost(meas, cal, q) <= _ls_cost(meas, cal, o) + 1e-9)
                links = links_for(meas, "average")
                F = fisher_information(truth, links.tx, links.rx, cal.a, cal.sigma_db)
                bnd.append(math.sqrt(float((relative_bound(F) ** 2).mean())))
            mo, mr, mb = float(np.median(ours)), float(np.median(orc)), float(np.median(bnd))
            print(
                f"  {n:4d} {ratio:9.1f} {trials:6d} {mo:7.3f} {mr:7.3f} {mo / mr:6.3f} {mo / mb:11.2f}"
                f" {mr / mb:12.2f} {float(np.median(ls)):7.3f} {lower:8d}/{trials:<3d}",
                flush=True,
            )


PAPER_LAYOUTS = {
    "6 x 7 m": np.array([[0.0, 0.0], [6.0, 0.0], [6.0, 7.0], [0.0, 7.0], [3.0, 3.5]]),
    "7 x 14 m": np.array([[0.0, 0.0], [7.0, 0.0], [7.0, 14.0], [0.0, 14.0], [3.5, 7.0]]),
}


def paper(args: argparse.Namespace) -> None:
    print("paper: 5 sensors, sensor 5 transmits 6 dB hot, sigma_dB/n_p = 1.0, 50 samples per direction")
    print(
        f"  {'layout':10s} {'trials':>6s} {'within 1 m: snapd':>18s} {'oracle':>7s} {'ratio':>6s}"
        f" {'offsets kept':>12s} {'offsets on':>10s} {'sensor 5 tx offset dB (on, median)':>35s}"
    )
    bias = np.array([0.0, 0.0, 0.0, 0.0, 6.0])
    for name, truth in PAPER_LAYOUTS.items():
        hits, hits_oracle, hits_on, found, kept = [], [], [], [], []
        rel_truth = relative_frame(truth, 0, 1, 2).apply(truth)
        for t in range(args.trials * 5):
            rng = np.random.default_rng(77 + t)
            cal = Calibration(a=-23.0, c=-45.0, sigma_db=2.3)
            meas = simulate(
                truth,
                a=cal.a,
                c=cal.c,
                sigma_db=cal.sigma_db,
                rng=rng,
                samples=50,
                sigma_fast_db=2.0,
                tx_offset_db=bias,
            )
            # snapd's defaults with the directions kept apart (a transmitter's bias shows in one).
            p = locate(meas, cal, options=LocateOptions(bidirectional="separate", covariance=False))
            hits.append(float((np.hypot(*(_xy(p) - rel_truth).T) <= 1.0).mean()))
            kept.append(float(bool(p.info["offsets"])))
            on = locate(
                meas, cal, options=LocateOptions(bidirectional="separate", offsets="on", covariance=False)
            )
            hits_on.append(float((np.hypot(*(_xy(on) - rel_truth).T) <= 1.0).mean()))
            found.append(on.nodes[4].tx_offset_db or 0.0)
            o = oracle(meas, cal, truth, tx_offset=bias)
            o_rel = relative_frame(o, 0, 1, 2).apply(o)
            hits_oracle.append(float((np.hypot(*(o_rel - rel_truth).T) <= 1.0).mean()))
        a, b = float(np.mean(hits)), float(np.mean(hits_oracle))
        print(
            f"  {name:10s} {len(hits):6d} {a:18.3f} {b:7.3f} {a / b:6.3f} {float(np.mean(kept)):12.2f}"
            f" {float(np.mean(hits_on)):10.3f} {float(np.median(found)):35.2f}"
        )


def coverage_se(inside: list[int], total: list[int]) -> tuple[float, float, float]:
    """Coverage, its binomial standard error over nodes and a standard error clustered by trial.

    The nodes of one trial share its frame and its noise draw, so their misses are correlated:
    the clustered error (the spread of per-trial counts) is the honest one, the binomial one a
    lower bound.
    """
    ins, tot = np.array(inside, dtype=float), np.array(total, dtype=float)
    n = float(tot.sum())
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    c = float(ins.sum()) / n
    binomial = math.sqrt(c * (1.0 - c) / n)
    k = ins.shape[0]
    clustered = math.sqrt(k / max(k - 1, 1) * float(((ins - c * tot) ** 2).sum())) / n
    return c, binomial, clustered


def coverage(args: argparse.Namespace) -> None:
    print("coverage: share of true positions inside the reported 95 % region (reported frame; the")
    print("  ellipse, or the mirror place's ellipse when the frame's reflection is uncertain)")
    print(
        f"  {'N':>4s} {'sigma/n_p':>9s} {'frame':>9s} {'trials':>6s} {'nodes':>6s} {'coverage':>8s}"
        f" {'binom se':>8s} {'trial se':>8s} {'mirrored':>8s}"
    )
    for n in args.sizes or (10, 30, 100):
        for ratio in (1.0, 1.7):
            for frame in ("relative", "absolute"):
                inside: list[int] = []
                total: list[int] = []
                mirrored = 0
                trials = max(3, args.trials if n <= 30 else args.trials // 4)
                for t in range(trials):
                    truth, meas, cal, _ = _sim_case(n, ratio, args.seed_base + 1000 * n + t)
                    if frame == "absolute":
                        k = [0, n // 3, 2 * n // 3, n - 1]
                        anchors = {i + 1: (float(truth[i, 0]), float(truth[i, 1])) for i in k}
                        p = locate(meas, cal, anchors=anchors)
                        ref = truth
                        skip = set(k)
                    else:
                        p = locate(meas, cal)
                        ref = relative_frame(truth, 0, 1, 2).apply(truth)
                        skip = {0, 1}  # fixed by the frame: zero (or rank-one) covariance
                    mirrored += int(p.info.get("reflection_p", 0.0) > REFLECTION_P)
                    hits = count = 0
                    for i, node in enumerate(p.nodes):
                        if i in skip or not node.localizable:
                            continue
                        count += 1
                        hits += int(covers(node, ref[i]))  # its ellipse or its mirror place's
                    inside.append(hits)
                    total.append(count)
                    if args.misses and frame == "relative" and hits < count:
                        _print_misses(t, p, ref, skip, meas, cal, truth)
                c, se, cse = coverage_se(inside, total)
                print(
                    f"  {n:4d} {ratio:9.1f} {frame:>9s} {trials:6d} {sum(total):6d} {c:8.3f}"
                    f" {se:8.3f} {cse:8.3f} {mirrored:8d}",
                    flush=True,
                )


def _print_misses(
    trial: int,
    p: Positions,
    ref: np.ndarray,
    skip: set[int],
    meas: Measurements,
    cal: Calibration,
    truth: np.ndarray,
) -> None:
    """One trial's misses: which sensors, how far out (squared Mahalanobis distance to the
    estimate), and whether a better optimum was there to find."""
    misses = []
    for i, node in enumerate(p.nodes):
        if i in skip or not node.localizable or covers(node, ref[i]):
            continue
        e = ref[i] - np.array([node.x, node.y])
        misses.append(f"{node.id}:{float(e @ np.linalg.solve(np.array(node.cov), e)):.1f}")
    cost = _ls_cost(meas, cal, _xy(p))
    best = _ls_cost(meas, cal, oracle(meas, cal, truth))
    print(
        f"    trial {trial}: reflection_p {float(p.info.get('reflection_p', 0.0)):.3f}, misses"
        f" (sensor:distance²) {' '.join(misses)}; cost {cost:.2f}, oracle's {best:.2f}",
        flush=True,
    )


def speed(args: argparse.Namespace) -> None:
    print("speed: sparse networks, degree about 12; one process, this run (machine shared)")
    sizes = (2000,) if args.quick else (2000, 10000)
    for n in sizes:
        rng = np.random.default_rng(n)
        spacing = 3.0
        side = spacing * math.sqrt(n)
        truth = rng.uniform(0.0, side, (n, 2))
        radius = spacing * math.sqrt(12.0 / math.pi) * 1.1
        cal = Calibration(a=-23.0, c=-37.7, sigma_db=3.9)
        t0 = time.perf_counter()
        meas = simulate(truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng, max_range_m=radius)
        t_gen = time.perf_counter() - t0
        links = links_for(meas, "average")
        deg = float(links.degree().mean())
        t0 = time.perf_counter()
        p = locate(meas, cal, options=LocateOptions(covariance=False))
        t_pos = time.perf_counter() - t0
        rmse = aligned_rmse(_xy(p), truth)
        t0 = time.perf_counter()
        locate(meas, cal)
        t_all = time.perf_counter() - t0
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print(
            f"  N={n:5d} degree {deg:4.1f}: positions {t_pos:6.2f} s (RMSE {rmse:.2f} m, {p.info['iterations']} iterations), "
            f"positions + covariances {t_all:6.2f} s, generation {t_gen:.2f} s, peak RSS {peak:.0f} MB"
        )


PARTS: dict[str, Callable[[argparse.Namespace], None]] = {
    "real": real,
    "sim": sim,
    "paper": paper,
    "coverage": coverage,
    "speed": speed,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("part", nargs="?", default="all", choices=[*PARTS, "all"])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--sizes", type=int, nargs="+", help="network sizes for sim and coverage")
    parser.add_argument(
        "--seed-base",
        type=int,
        default=5000,
        help="coverage: trial t at N nodes draws seed BASE + 1000 N + t",
    )
    parser.add_argument("--misses", action="store_true", help="coverage: print each missing trial's misses")
    args = parser.parse_args()
    for name, fn in PARTS.items():
        if args.part in (name, "all"):
            fn(args)


if __name__ == "__main__":
    main()
