"""Honest uncertainty of the recursive estimator: how often the 95 % ellipse holds the truth.

    python -m benchmarks.recursive_coverage [NETWORKS]     # default 120 networks of 10 sensors

Synthetic networks where the model holds (``benchmarks.synthetic``: all pairs, sigma 2 dB static
shadowing, 1 dB fast fading, two polls per pair and sweep), streamed report by report; the truth
is put into the paper's frame (sensors 1, 2, 3) and every sensor but the first is scored: sensor 2
on its one free coordinate (|error| <= 1.96 sigma), the others by their 2-D 95 % ellipse. The
batch ``locate`` on the same samples is scored beside it. Target: 90-97 %. The standard error is the
binomial one over the sensors scored (sensors of one network are not quite independent: a rough
lower bound).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from benchmarks.synthetic import make_network, reports
from snapd.estimator import Positions, RecursiveEstimator, RecursiveOptions, locate
from snapd.estimator.coordinates import relative_frame
from snapd.estimator.uncertainty import covers


def score(p: Positions, truth: np.ndarray, ids: list[int]) -> tuple[int, int]:
    nodes = p.by_id()
    hits = 0
    for k, i in enumerate(ids[1:], start=1):
        n = nodes[i]
        cov = np.array(n.cov)
        err = np.array([n.x, n.y]) - truth[k]
        if k == 1:
            hits += bool(abs(err[0]) <= 1.96 * np.sqrt(cov[0, 0]))
        else:
            hits += covers(n, truth[k])  # its ellipse, or its mirror place's
    return hits, len(ids) - 1


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.recursive_coverage", description=(__doc__ or "").splitlines()[0]
    )
    parser.add_argument("networks", nargs="?", type=int, default=120, help="how many networks (default 120)")
    count = parser.parse_args(argv).networks
    totals = {"recursive": [0, 0], "batch locate": [0, 0]}
    for seed in range(count):
        net = make_network(10, sigma_db=2.0, sigma_fast_db=1.0, polls=2, seed=100 + seed)
        ids = sorted(net.positions)
        pts = np.array([net.positions[i] for i in ids])
        truth = relative_frame(pts, 0, 1, 2).apply(pts)
        est = RecursiveEstimator(net.calibration, options=RecursiveOptions(sigma_fast_db=1.0))
        for report in reports(net):
            est.update(report)
        for name, result in (
            ("recursive", est.positions()),
            ("batch locate", locate(net.samples, net.calibration)),
        ):
            hits, n = score(result, truth, ids)
            totals[name][0] += hits
            totals[name][1] += n
    for name, (hits, n) in totals.items():
        share = hits / n
        se = (share * (1.0 - share) / n) ** 0.5  # binomial standard error (sensors taken as independent)
        print(
            f"{name:14s} 95 % ellipse holds the truth for {hits}/{n} = {share:.1%} (standard error {se:.1%})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
