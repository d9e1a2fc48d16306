"""Channels at equal airtime, offline: the RMSE's improvement against the bound's, at the truth.

``benchmarks.channels`` runs the daemon and compares the served RMSE with the bound the solve
reports (``info.crb_rms_m``), which is evaluated at the *estimated* layout: a worse estimate
(one channel) is a layout whose bound is larger, so that bound's improvement mixes the estimate's
improvement into the bound's. This script measures the same comparison without the daemon
(``snapd.sim.offline.round_samples``: lab-2g4, 8 polls on the home channel against 1 poll on
each of 8 channels, the scenario's calibration, anchor-free ``locate``, RMSE after the best rigid
alignment) and gives the bound two ways: at the estimate (as served) and at the true layout,
with the very links and per-link sigma of the solve (``batch.pipeline.fit``'s problem).

Run: ``python -m benchmarks.channels_bound [--seeds 30]``
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from snapd.estimator import Calibration, LocateOptions, Measurements, locate
from snapd.estimator.batch.pipeline import fit
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.uncertainty import fisher_information, relative_bound
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples

CHANNELS = (26, 11, 16, 21, 13, 18, 23, 15)
"""As ``benchmarks.channels``: the home channel, then others spread over the band."""
POLLS = 8


def bound_at_truth(meas: Measurements, cal: Calibration, truth: dict[int, tuple[float, float]]) -> float:
    """The relative Cramer-Rao bound (RMS over the sensors, m) of the solve's own links and per-link
    sigma (``batch.pipeline.fit``'s problem: a link measured on K channels has the smaller static
    sigma), evaluated at the true layout rather than at the estimate."""
    problem = fit(meas, cal, {}, LocateOptions()).problem
    T = np.array([truth[int(i)] for i in meas.node_ids])
    F = fisher_information(T, problem.links.tx, problem.links.rx, problem.channel.a, problem.sigma)
    return float(np.sqrt((relative_bound(F, T) ** 2).mean()))


def one(seed: int, k: int) -> tuple[float, float, float]:
    """(RMSE, bound at the estimate, bound at the truth) of one network on ``k`` channels."""
    sc = load_scenario("lab-2g4")
    cal = sc.calibration
    truth = {n.id: (n.x, n.y) for n in sc.nodes}
    samples = round_samples(sc, polls=POLLS // k, seed=seed, channels=CHANNELS[:k] if k > 1 else ())
    meas = Measurements.from_samples(samples, cal)
    positions = locate(meas, cal)
    ids = [int(i) for i in meas.node_ids]
    T = np.array([truth[i] for i in ids])
    xy = positions.xy()
    rmse = aligned_rmse(np.array([xy[i] for i in ids]), T)
    return rmse, float(positions.info["crb_rms_m"]), bound_at_truth(meas, cal, truth)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.channels_bound")
    parser.add_argument("--seeds", type=int, default=30)
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    got = {k: np.array([one(seed, k) for seed in range(1, args.seeds + 1)]) for k in (1, 8)}
    print(f"lab-2g4, {POLLS} polls on 1 channel against 1 poll on each of 8, {args.seeds} seeds")
    change = {}
    for col, name in enumerate(("RMSE", "bound at the estimate", "bound at the truth")):
        one_ch, eight = got[1][:, col].mean(), got[8][:, col].mean()
        change[name] = eight / one_ch - 1.0
        print(
            f"{name:22s} 1 channel {one_ch:.3f} m  8 channels {eight:.3f} m  change {100 * change[name]:+.1f} %"
        )
    diff = got[8][:, 0] - got[1][:, 0]
    print(f"RMSE paired difference {diff.mean():+.3f} +- {diff.std(ddof=1) / math.sqrt(diff.size):.3f} m")
    for name in ("bound at the estimate", "bound at the truth"):
        print(f"RMSE improvement / {name}'s: {change['RMSE'] / change[name]:.2f}x")
    print(f"wall {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
