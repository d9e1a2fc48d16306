"""``optima = "mean"`` (the posterior mean over the distinct optima, ``batch.mixture``) against the
default ``"best"`` (the lowest cost), paired on the same draws.

    python -m benchmarks.optima_mean [--sets sim10 sim30 paper office lab-2g4 channels real]
        [--trials K] [--seeds K] [--no-volume]

Sets (each case solved twice, ``covariance=False``, everything else snapd's defaults):

- ``sim10``, ``sim30``: ``benchmarks.estimator_accuracy``'s simulated networks (static log-normal
  shadowing, the model holds), sigma/n_p 1.0 and 1.7, ``--trials`` draws at 10 nodes (half as
  many at 30), the oracle's RMSE beside (true channel, started at the truth);
- ``paper``: the paper's two 5-sensor layouts re-created (sensor 5 transmitting 6 dB hot,
  directions apart), ``--trials`` draws each, with the share of sensors within 1 m in the
  relative frame;
- ``office``, ``lab-2g4``: ``snapd sim SCENARIO --measurements`` (20 polls), seeds 1..``--seeds``,
  the scenario's calibration;
- ``channels``: ``benchmarks.channels_locate``'s networks (lab-2g4, 8 channels, one poll each,
  calibrated on seed + 1000), anchor-free and with the 4 corner sensors as anchors;
- ``real``: patwari44 and utah-rti28 (``benchmarks.suite``'s data and calibrations), anchor-free
  and with 4 corner anchors.

Per set: the mean RMSE of each (anchor-free: after the best rigid alignment with reflection;
anchored: absolute, anchors left out), the paired difference (mean - best) with its standard
error, the same for the squared RMSE (what the posterior mean minimizes in expectation), the
medians, and in how many cases more than one optimum was averaged; for those, how the weights
fare (the best optimum's mean weight beside how often it is the one nearest the truth: calibrated
weights have the two alike). ``--no-volume`` weighs the
optima by ``exp(-cost)`` alone (no curvature term), for comparison.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from benchmarks.channels_locate import anchor_ids
from benchmarks.estimator_accuracy import PAPER_LAYOUTS, _sim_case, oracle
from benchmarks.suite import real_sets
from snapd.domain import Sample
from snapd.estimator import Calibration, LocateOptions, Measurements, Positions, fit_calibration, locate
from snapd.estimator.batch import mixture, pipeline
from snapd.estimator.coordinates import aligned_rmse, relative_frame
from snapd.estimator.synthetic import simulate
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples

SETS = ("sim10", "sim30", "paper", "office", "lab-2g4", "channels", "real")


@dataclass(frozen=True, slots=True)
class Case:
    group: str
    data: Measurements | list[Sample]
    calibration: Calibration
    truth: dict[int, tuple[float, float]]
    anchors: tuple[int, ...] = ()
    bidirectional: str = "average"
    oracle_m: float | None = None
    relative_truth: np.ndarray | None = None  # the paper's: the share within 1 m in this frame


@dataclass(slots=True)
class Tally:
    best: list[float] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    averaged: int = 0
    oracle: list[float] = field(default_factory=list)
    within_best: list[float] = field(default_factory=list)
    within_mean: list[float] = field(default_factory=list)
    # Per averaged case: the weight of the optimum nearest the truth, and whether that is the best.
    nearest_weight: list[float] = field(default_factory=list)
    nearest_is_best: list[float] = field(default_factory=list)
    best_weight: list[float] = field(default_factory=list)


def _rmse(p: Positions, case: Case) -> float:
    return _score(p.xy(), case)


def _score(xy: Mapping[int, tuple[float, float]], case: Case) -> float:
    ids = sorted(case.truth)
    if not case.anchors:
        return aligned_rmse(np.array([xy[i] for i in ids]), np.array([case.truth[i] for i in ids]))
    err = [math.dist(xy[i], case.truth[i]) for i in ids if i not in case.anchors]
    return float(np.sqrt(np.mean(np.square(err))))


def _options(case: Case, optima: str) -> LocateOptions:
    return LocateOptions(covariance=False, optima=optima, bidirectional=case.bidirectional)  # type: ignore[arg-type]


def _solve(case: Case, optima: str) -> Positions:
    given = {i: case.truth[i] for i in case.anchors}
    return locate(case.data, case.calibration, anchors=given or None, options=_options(case, optima))


def _optima_scores(case: Case) -> tuple[list[float], list[float]] | None:
    """The averaged optima's RMSEs and weights (the mean solve's ``batch.mixture``), or None."""
    meas = (
        case.data
        if isinstance(case.data, Measurements)
        else Measurements.from_samples(case.data, case.calibration)
    )
    given = {i: case.truth[i] for i in case.anchors}
    mix = pipeline.fit(meas, case.calibration, given, _options(case, "mean")).optima
    if mix is None:
        return None
    ids = [int(k) for k in meas.node_ids]
    scores = [
        _score({k: (float(x[i, 0]), float(x[i, 1])) for i, k in enumerate(ids)}, case) for x in mix.positions
    ]
    return scores, [float(w) for w in mix.weights]


def _as_truth(meas: Measurements, xy: np.ndarray) -> dict[int, tuple[float, float]]:
    return {int(k): (float(xy[i, 0]), float(xy[i, 1])) for i, k in enumerate(meas.node_ids)}


def sim_cases(n: int, trials: int) -> Iterator[Case]:
    for ratio in (1.0, 1.7):
        for t in range(trials):
            truth, meas, cal, _ = _sim_case(n, ratio, 1000 * n + t)
            o = aligned_rmse(oracle(meas, cal, truth), truth)
            yield Case(f"sim {n} nodes, sigma/n_p {ratio}", meas, cal, _as_truth(meas, truth), oracle_m=o)


def paper_cases(trials: int) -> Iterator[Case]:
    bias = np.array([0.0, 0.0, 0.0, 0.0, 6.0])
    for name, truth in PAPER_LAYOUTS.items():
        rel = relative_frame(truth, 0, 1, 2).apply(truth)
        for t in range(trials):
            rng = np.random.default_rng(77 + t)
            cal = Calibration(a=-23.0, c=-45.0, sigma_db=2.3)
            meas = simulate(
                truth, a=cal.a, c=cal.c, sigma_db=cal.sigma_db, rng=rng, samples=50, sigma_fast_db=2.0,
                tx_offset_db=bias,
            )  # fmt: skip
            yield Case(
                f"paper {name}",
                meas,
                cal,
                _as_truth(meas, truth),
                bidirectional="separate",
                relative_truth=rel,
            )


def scenario_cases(name: str, seeds: int) -> Iterator[Case]:
    sc = load_scenario(name)
    truth = sc.truth()
    for seed in range(1, seeds + 1):
        samples = round_samples(sc, polls=20, seed=seed)
        ids = {s.tx for s in samples} | {s.rx for s in samples}
        yield Case(name, samples, sc.calibration, {i: truth[i] for i in sorted(ids) if i in truth})


def channel_cases(seeds: int) -> Iterator[Case]:
    sc = load_scenario("lab-2g4")
    truth = {n.id: (n.x, n.y) for n in sc.nodes}
    channels = sc.channels[:8]
    for seed in range(1, seeds + 1):
        samples = round_samples(sc, polls=1, seed=seed, channels=channels)
        session = round_samples(sc, polls=1, seed=1000 + seed, channels=channels)
        cal = fit_calibration(session, truth).calibration
        yield Case("channels anchor-free", samples, cal, truth)
        yield Case("channels 4 anchors", samples, cal, truth, tuple(anchor_ids(truth, sc.area)))


def real_cases() -> Iterator[Case]:
    for ds in real_sets():
        yield Case(f"{ds.name} anchor-free", ds.samples, ds.calibration, ds.truth)
        yield Case(f"{ds.name} 4 anchors", ds.samples, ds.calibration, ds.truth, ds.corners)


def _within(p: Positions, rel: np.ndarray) -> float:
    xy = np.array([[n.x, n.y] for n in p.nodes])
    return float((np.hypot(*(xy - rel).T) <= 1.0).mean())


def _se(d: np.ndarray) -> float:
    return float(d.std(ddof=1) / math.sqrt(d.shape[0])) if d.shape[0] > 1 else math.nan


def report(tallies: dict[str, Tally]) -> None:
    print(
        f"  {'set':36s} {'cases':>5s} {'avg':>4s} {'best m':>7s} {'mean m':>7s} {'diff':>7s} {'se':>6s}"
        f" {'d RMSE^2':>8s} {'se':>6s} {'med best':>8s} {'med mean':>8s} {'oracle':>7s}"
    )
    for name, t in tallies.items():
        b, m = np.array(t.best), np.array(t.mean)
        d, d2 = m - b, m**2 - b**2
        o = f"{np.mean(t.oracle):7.3f}" if t.oracle else f"{'':7s}"
        print(
            f"  {name:36s} {b.shape[0]:5d} {t.averaged:4d} {b.mean():7.3f} {m.mean():7.3f} {d.mean():+7.3f}"
            f" {_se(d):6.3f} {d2.mean():+8.3f} {_se(d2):6.3f} {np.median(b):8.3f} {np.median(m):8.3f} {o}"
        )
        if t.nearest_weight:
            print(
                f"  {'':36s} weights: best's mean {np.mean(t.best_weight):.3f}, the best nearest the truth in"
                f" {np.mean(t.nearest_is_best):.3f} of {len(t.nearest_weight)}; the nearest's mean weight"
                f" {np.mean(t.nearest_weight):.3f}"
            )
        if t.within_best:
            w = np.array(t.within_mean) - np.array(t.within_best)
            print(
                f"  {'':36s} share within 1 m (relative frame): {np.mean(t.within_best):.3f} -> "
                f"{np.mean(t.within_mean):.3f} ({w.mean():+.3f} +- {_se(w):.3f})"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.optima_mean")
    parser.add_argument("--sets", nargs="+", choices=SETS, default=list(SETS))
    parser.add_argument("--trials", type=int, default=50, help="draws per simulated set (sim30: half)")
    parser.add_argument("--seeds", type=int, default=20, help="seeds of office, lab-2g4 and channels")
    parser.add_argument("--no-volume", action="store_true", help="weights exp(-cost) only")
    args = parser.parse_args(argv)
    if args.no_volume:
        mixture.log_volume = lambda *_args, **_kw: 0.0
    makers: dict[str, Callable[[], Iterator[Case]]] = {
        "sim10": lambda: sim_cases(10, args.trials),
        "sim30": lambda: sim_cases(30, max(args.trials // 2, 2)),
        "paper": lambda: paper_cases(args.trials),
        "office": lambda: scenario_cases("office", args.seeds),
        "lab-2g4": lambda: scenario_cases("lab-2g4", args.seeds),
        "channels": lambda: channel_cases(args.seeds),
        "real": real_cases,
    }
    t0 = time.perf_counter()
    tallies: dict[str, Tally] = {}
    for name in args.sets:
        for case in makers[name]():
            t = tallies.setdefault(case.group, Tally())
            best, mean = _solve(case, "best"), _solve(case, "mean")
            t.best.append(_rmse(best, case))
            t.mean.append(_rmse(mean, case))
            t.averaged += int(mean.info.get("optima") is not None and mean.info["optima"]["count"] > 1)
            if case.oracle_m is not None:
                t.oracle.append(case.oracle_m)
            if case.relative_truth is not None:
                t.within_best.append(_within(best, case.relative_truth))
                t.within_mean.append(_within(mean, case.relative_truth))
            scored = _optima_scores(case) if mean.info.get("optima") is not None else None
            if scored is not None:
                rmse, w = scored
                k = int(np.argmin(rmse))
                t.nearest_weight.append(w[k])
                t.nearest_is_best.append(float(k == 0))
                t.best_weight.append(w[0])
    one, five, _ = os.getloadavg()
    print(f"optima mean against best ({'no volume term' if args.no_volume else 'Laplace weights'}); "
          f"{time.perf_counter() - t0:.0f} s, load {one:.1f} (5 min {five:.1f})")  # fmt: skip
    report(tallies)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
