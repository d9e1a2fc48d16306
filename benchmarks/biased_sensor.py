"""The seed paper's failure re-created: one biased sensor in a 5-sensor network (issue 12, item 3).

    python -m benchmarks.biased_sensor [--draws 20] [--bias-db 6] [--no-gtsam]

The paper's two experiments are the simulator's scenarios ``paper-exp1`` (6 x 7 m) and
``paper-exp2`` (7 x 14 m): five Mica2 sensors reading CC1000 ADC counts, the scenarios' own radio
(shadowing, asymmetry, fading, drift, per-node offsets of 1 dB std). Sensor 5's transmitter is
``--bias-db`` hot (the scenarios ship 8 dB; the paper's case is re-created at 6 dB), and each
network is also run with no biased sensor (the fault removed). For every draw:

- the calibration is fitted on a separate campaign (four ``snapd.sim.calibration_session``: the
  same sensors on a line at known distances, sensor 5 as biased there as in the network), one line
  for the network (``fit_calibration``, not per sensor: like the paper's, it does not know sensor 5);
- one 20-poll round of the network (``snapd.sim.round_samples``) is located with that calibration.

Methods, all with that calibration: snapd's default ``locate``; ``offsets="on"``; the oracle
(maximum likelihood in the RSS domain with per-node transmit / receive offsets and their prior,
directions separate, started at the true layout); GTSAM LM (range factors, sigma proportional to
distance, from classical MDS; the ``bench`` extra, skipped without it).

Scored in the paper's frame (sensor 1 at the origin, sensor 2 on +x, sensor 3 at y > 0): the share
of sensors within 1 m of the truth, and sensor 5's alone; the aligned RMSE; how often sensor 5 is
flagged ``biased``, how many flags the other sensors got (over all draws) and sensor 5's estimated
transmit offset in dB (median).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from snapd.domain import Sample
from snapd.estimator import Calibration, LocateOptions, fit_calibration, locate
from snapd.estimator.batch import solver
from snapd.estimator.bidirectional import links_for
from snapd.estimator.calibration import units_per_db
from snapd.estimator.coordinates import aligned_rmse, relative_frame
from snapd.estimator.model import Measurements, link_channel
from snapd.estimator.offsets import OFFSET_SIGMA_DB
from snapd.sim import Scenario, calibration_session, load_scenario, round_samples
from snapd.sim.faults import Biased, Fault
from snapd.sim.offline import calibration_layout

SCENARIOS = ("paper-exp1", "paper-exp2")
BIASED_NODE = 5
POLLS = 20
SEED = 1200
CAMPAIGN_SESSIONS = 4


def scenario_with_bias(name: str, bias_db: float) -> Scenario:
    """The built-in scenario with sensor 5's transmitter ``bias_db`` hot (0: no biased sensor)."""
    sc = load_scenario(name)
    faults: list[Fault] = [f for f in sc.faults if not isinstance(f, Biased)]
    if bias_db:
        faults.append(Biased(node=BIASED_NODE, tx_offset_db=bias_db))
    return dataclasses.replace(sc, faults=tuple(faults))


def truth_of(sc: Scenario) -> tuple[list[int], np.ndarray]:
    ids = [n.id for n in sc.nodes]
    return ids, np.array([[n.x, n.y] for n in sc.nodes])


def campaign_calibration(sc: Scenario, seed: int) -> Calibration:
    """One line for the network, fitted on ``CAMPAIGN_SESSIONS`` calibration sessions (the sensors
    on a line at known distances, each session its own line length and shadowing draw): one
    session's 10 pairs leave the slope 20 % uncertain, which would swamp everything else."""
    longest = max(n.x for n in calibration_layout(sc).nodes)
    samples: list[Sample] = []
    positions: dict[int, tuple[float, float]] = {}
    for k in range(CAMPAIGN_SESSIONS):
        length = longest * (0.6 + 0.4 * k / max(CAMPAIGN_SESSIONS - 1, 1))
        got, rows = calibration_session(sc, polls=POLLS, seed=seed * CAMPAIGN_SESSIONS + k, longest_m=length)
        # Each session's sensors under ids of their own, so that one fit sees every session's geometry.
        base = 100 * (k + 1)
        samples += [dataclasses.replace(s, tx=s.tx + base, rx=s.rx + base) for s in got]
        positions.update({r.id + base: (r.x, r.y) for r in rows})
    return fit_calibration(samples, positions).calibration


def in_paper_frame(xy: np.ndarray) -> np.ndarray:
    return relative_frame(xy, 0, 1, 2).apply(xy)


def oracle(samples: list[Sample], cal: Calibration, truth: np.ndarray) -> np.ndarray:
    """Offsets estimated with snapd's prior, directions separate, started at the true layout."""
    meas = Measurements.from_samples(samples, cal)
    links = links_for(meas, "separate")
    channel = link_channel(links, cal, meas.node_ids)
    sigma = solver.rss_sigma(links, cal.sigma_db, separate_pairs=True)
    prior = OFFSET_SIGMA_DB * abs(units_per_db(cal.unit))
    problem = solver.Problem(links, channel, sigma, offsets=True, offset_sigma_db=prior)
    return solver.levenberg_marquardt(problem, truth, max_iterations=200).positions


def gtsam_positions(samples: list[Sample], cal: Calibration, ids: list[int]) -> np.ndarray:
    from benchmarks.peers import gtsam_lm, pair_ranges
    from snapd.estimator.starts import classical_mds

    D, sigma = pair_ranges(samples, ids, cal)
    return gtsam_lm(D, sigma, classical_mds(D), huber=False)


@dataclasses.dataclass(slots=True)
class Score:
    within: list[float] = dataclasses.field(default_factory=list)  # share of sensors within 1 m
    s5: list[float] = dataclasses.field(default_factory=list)  # sensor 5 within 1 m
    flagged: int = 0
    others_flagged: int = 0  # sensors other than 5 flagged ``biased`` (over all draws)
    tx5_db: list[float] = dataclasses.field(default_factory=list)
    aligned: list[float] = dataclasses.field(default_factory=list)  # RMSE after the best rigid map

    def add(self, est: np.ndarray, truth: np.ndarray) -> None:
        e = np.hypot(*(in_paper_frame(est) - in_paper_frame(truth)).T)
        self.within.append(float((e <= 1.0).mean()))
        self.s5.append(float(e[BIASED_NODE - 1] <= 1.0))
        self.aligned.append(aligned_rmse(est, truth))


Method = Callable[[list[Sample], Calibration, np.ndarray, list[int], Score], None]


def _snapd(options: LocateOptions) -> Method:
    def run(samples: list[Sample], cal: Calibration, truth: np.ndarray, ids: list[int], score: Score) -> None:
        p = locate(samples, cal, options=options)
        xy = p.xy()
        score.add(np.array([xy[i] for i in ids]), truth)
        node = next(n for n in p.nodes if n.id == BIASED_NODE)
        score.flagged += int("biased" in node.flags)
        score.others_flagged += sum("biased" in n.flags for n in p.nodes if n.id != BIASED_NODE)
        if node.tx_offset_db is not None:
            score.tx5_db.append(node.tx_offset_db)
        elif node.offset_db is not None:
            score.tx5_db.append(node.offset_db)

    return run


def methods(with_gtsam: bool) -> dict[str, Method]:
    out: dict[str, Method] = {
        "default": _snapd(LocateOptions()),
        "offsets on": _snapd(LocateOptions(offsets="on")),
        "on separate": _snapd(LocateOptions(offsets="on", bidirectional="separate")),
        "oracle": lambda s, c, t, i, sc: sc.add(oracle(s, c, t), t),
    }
    if with_gtsam:
        out["gtsam"] = lambda s, c, t, i, sc: sc.add(gtsam_positions(s, c, i), t)
    return out


def run(
    draws: int, bias_db: float, with_gtsam: bool, names: Sequence[str] = SCENARIOS
) -> dict[str, dict[str, Score]]:
    """Scores by case (``"<scenario> biased"`` / ``"<scenario> unbiased"``) and method."""
    out: dict[str, dict[str, Score]] = {}
    chosen = methods(with_gtsam)
    for name in names:
        for bias in (bias_db, 0.0):
            sc = scenario_with_bias(name, bias)
            ids, truth = truth_of(sc)
            scores = {m: Score() for m in chosen}
            for d in range(draws):
                cal = campaign_calibration(sc, SEED + 2 * d)
                samples = round_samples(sc, polls=POLLS, seed=SEED + 2 * d + 1)
                for m, fn in chosen.items():
                    fn(samples, cal, truth, ids, scores[m])
            out[f"{name} {'biased' if bias else 'unbiased'}"] = scores
    return out


def _mean(v: Sequence[float]) -> float:
    return float(np.mean(v)) if len(v) else math.nan


def report(results: dict[str, dict[str, Score]], draws: int) -> None:
    print(
        f"  {'case':22s} {'method':12s} {'within 1 m':>10s} {'sensor 5':>8s} {'aligned m':>9s}"
        f" {'flagged 5':>9s} {'others':>6s} {'tx5 dB':>7s}"
    )
    for case, scores in results.items():
        for m, s in scores.items():
            tx = f"{float(np.median(s.tx5_db)):7.2f}" if s.tx5_db else f"{'-':>7s}"
            snapd = m not in ("oracle", "gtsam")
            flagged = f"{s.flagged:4d}/{draws:<4d}" if snapd else f"{'-':>9s}"
            others = f"{s.others_flagged:6d}" if snapd else f"{'-':>6s}"
            print(
                f"  {case:22s} {m:12s} {_mean(s.within):10.3f} {_mean(s.s5):8.2f} {_mean(s.aligned):9.2f}"
                f" {flagged} {others} {tx}"
            )
    for kind in ("biased", "unbiased"):
        cases = [c for c in results if c.endswith(" " + kind)]
        pooled = {m: _mean([v for c in cases for v in results[c][m].within]) for m in results[cases[0]]}
        line = "  ".join(f"{m} {v:.3f}" for m, v in pooled.items())
        ratio = pooled["default"] / pooled["oracle"] if pooled.get("oracle") else math.nan
        print(f"  both layouts, {kind:8s}: {line}  (default / oracle {ratio:.3f})")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--draws", type=int, default=20, help="noise draws per network (default 20)")
    parser.add_argument("--bias-db", type=float, default=6.0, help="sensor 5's transmit bias (default 6 dB)")
    parser.add_argument("--no-gtsam", action="store_true", help="leave GTSAM out")
    args = parser.parse_args(argv)
    with_gtsam = not args.no_gtsam
    if with_gtsam:
        try:
            import gtsam  # noqa: F401
        except ImportError:
            print("gtsam is not installed (the bench extra): GTSAM left out")
            with_gtsam = False
    t0 = time.perf_counter()
    print(
        f"biased sensor: paper-exp1 / paper-exp2, sensor {BIASED_NODE} {args.bias_db:g} dB hot or unbiased, "
        f"{args.draws} draws, campaign calibration, {POLLS} polls; paper's frame"
    )
    results = run(args.draws, args.bias_db, with_gtsam)
    report(results, args.draws)
    print(f"  ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
