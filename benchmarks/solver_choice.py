"""snapd's default beside the two solves it chooses between, on every data set (issue 12 item 4).

    python -m benchmarks.solver_choice [--seeds K] [--lab-seeds K] [--hall-seeds K] [--only NAME ...]

For each data set and frame: snapd's default ``locate``; ``blend = "off"`` (the RSS-domain solve,
solver "ml", alone: the default before the blend); ``solver = "ranges"`` (distances from eq. 1,
std proportional to the measured distance, Huber, snapd's own multi-start); and GTSAM
Levenberg-Marquardt with range factors of sigma proportional to distance, with and without a Huber
kernel, from classical MDS (the suite's peers). Anchor-free the default is the ml solve alone, so
the ``blend off`` column is left out there. Anchor-free: RMSE after the best rigid alignment (with
reflection); anchored (the four sensors nearest the corners): absolute RMSE of the others.

Data sets (each method gets the same samples and calibration):

- ``benchmarks.suite``'s: patwari44, utah-rti28 (from ../shared/data, skipped when absent) and the
  simulated departures from the model (heavy tails, antenna gains, correlated shadowing, walls),
  ``--seeds`` draws each;
- ``benchmarks.channels_locate``'s lab-2g4 networks (10 sensors, 8 channels, calibrated on a second
  draw), ``--lab-seeds`` of them; their GTSAM runs on the channel-combined ranges as there; the
  rows are summarized by their mean;
- ``snapd sim hall --seed K --measurements`` (100 sensors in 40 x 25 m, walls of 12 dB; one round of
  20 polls) with the scenario's own calibration, ``--hall-seeds`` of them.

Needs the ``bench`` extra (gtsam).
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace

import numpy as np

from benchmarks import bench_extra
from benchmarks import channels_locate as lab
from benchmarks.peers import gtsam_lm, pair_ranges
from benchmarks.suite import KINDS, _corners, real_sets, simulated
from snapd.cli.sim import POLLS
from snapd.domain import Sample
from snapd.estimator import Calibration, LocateOptions, fit_calibration, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.starts import classical_mds
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples

DEFAULT = LocateOptions(covariance=False)
VARIANTS = {
    "default": DEFAULT,
    "blend off": replace(DEFAULT, blend="off"),
    "ranges": replace(DEFAULT, solver="ranges"),
}
PEERS = ("gtsam", "gtsam+huber")
COLUMNS = (*VARIANTS, *PEERS)


@dataclass(frozen=True, slots=True)
class Case:
    name: str
    group: str  # rows of one group are also summarized by their mean
    samples: list[Sample]
    calibration: Calibration
    truth: dict[int, tuple[float, float]]
    corners: tuple[int, ...]
    combined: bool  # GTSAM on channel-combined ranges (channels_locate) or eq. 1 per pair


def cases(seeds: int, lab_seeds: int, hall_seeds: int) -> Iterator[Case]:
    for ds in real_sets():
        yield Case(ds.name, ds.name, ds.samples, ds.calibration, ds.truth, ds.corners, False)
    for kind in KINDS:
        for seed in range(1, seeds + 1):
            ds = simulated(kind, seed)
            yield Case(ds.name, f"sim {kind}", ds.samples, ds.calibration, ds.truth, ds.corners, False)
    sc = load_scenario(lab.SCENARIO)
    channels = sc.channels[:8]
    truth = {n.id: (n.x, n.y) for n in sc.nodes}
    for seed in range(1, lab_seeds + 1):
        samples = round_samples(sc, polls=1, seed=seed, channels=channels)
        session = round_samples(sc, polls=1, seed=lab.CALIBRATION_SEED + seed, channels=channels)
        cal = fit_calibration(session, truth).calibration
        corners = tuple(lab.anchor_ids(truth, sc.area))
        yield Case(f"lab-2g4 #{seed}", "lab-2g4", samples, cal, truth, corners, True)
    hall = load_scenario("hall")
    truth = {n.id: (n.x, n.y) for n in hall.nodes}
    for seed in range(1, hall_seeds + 1):
        samples = round_samples(hall, polls=POLLS, seed=seed)
        yield Case(f"hall #{seed}", "hall", samples, hall.calibration, truth, _corners(truth), False)


def score(
    xy: dict[int, tuple[float, float]], truth: dict[int, tuple[float, float]], anchors: Sequence[int]
) -> float:
    ids = sorted(truth)
    if not anchors:
        return aligned_rmse(np.array([xy[i] for i in ids]), np.array([truth[i] for i in ids]))
    err = [math.dist(xy[i], truth[i]) ** 2 for i in ids if i not in anchors]
    return math.sqrt(float(np.mean(err)))


def _peer(case: Case, anchors: Sequence[int], huber: bool) -> dict[int, tuple[float, float]]:
    ids = sorted(case.truth)
    if case.combined:
        D, sigma = lab.combined_ranges(case.samples, ids, case.calibration)
    else:
        D, sigma = pair_ranges(case.samples, ids, case.calibration)
    anchor_idx = {ids.index(i): case.truth[i] for i in anchors}
    g = gtsam_lm(D, sigma, classical_mds(D), huber=huber, anchors=anchor_idx or None)
    return {i: (float(g[k, 0]), float(g[k, 1])) for k, i in enumerate(ids)}


def evaluate(case: Case) -> dict[str, float]:
    """RMSE per ``frame:column`` (frames ``free``, ``anch``), and snapd's default's CPU seconds."""
    out: dict[str, float] = {}
    for frame, anchors in (("free", ()), ("anch", case.corners)):
        given = {i: case.truth[i] for i in anchors}
        for name, opts in VARIANTS.items():
            if frame == "free" and name == "blend off":
                continue  # anchor-free the default is the ml solve alone
            t0 = time.process_time()
            xy = locate(case.samples, case.calibration, anchors=given, options=opts).xy()
            if name == "default":
                out[f"cpu:{frame}"] = time.process_time() - t0
            out[f"{frame}:{name}"] = score(xy, case.truth, anchors)
        for peer in PEERS:
            out[f"{frame}:{peer}"] = score(_peer(case, anchors, peer == "gtsam+huber"), case.truth, anchors)
    return out


def _line(name: str, r: dict[str, float]) -> str:
    cells = []
    for frame in ("free", "anch"):
        cells.append(
            " ".join(f"{r[f'{frame}:{c}']:9.2f}" if f"{frame}:{c}" in r else f"{'=':>9s}" for c in COLUMNS)
        )
    return f"{name:22s} | {cells[0]} | {cells[1]}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=3, help="draws per simulated channel (default 3)")
    parser.add_argument("--lab-seeds", type=int, default=20, help="lab-2g4 networks (default 20)")
    parser.add_argument("--hall-seeds", type=int, default=3, help="hall rounds (default 3)")
    parser.add_argument("--only", nargs="+", help="data sets whose name starts with one of these")
    args = parser.parse_args(argv)
    if bench_extra.missing("gtsam"):
        return 0
    heads = " ".join(f"{c:>9s}" for c in COLUMNS)
    print(f"{'data set':22s} | anchor-free: {heads} | anchored: {heads}")
    groups: dict[str, list[dict[str, float]]] = {}
    for case in cases(args.seeds, args.lab_seeds, args.hall_seeds):
        if args.only and not any(case.name.startswith(o) for o in args.only):
            continue
        r = evaluate(case)
        groups.setdefault(case.group, []).append(r)
        print(f"{_line(case.name, r)} | cpu {r['cpu:free'] + r['cpu:anch']:.1f} s", flush=True)
    print("means per group:")
    for group, rows in groups.items():
        mean = {k: float(np.mean([row[k] for row in rows])) for k in rows[0]}
        print(f"{_line(f'{group} ({len(rows)})', mean)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
