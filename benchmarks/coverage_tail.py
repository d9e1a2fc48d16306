"""Old and new 95 % regions from one run: the bootstrap's mean factor against its calibrated quantile.

    python -m benchmarks.coverage_tail [--sizes N ...] [--trials K] [--seed-base BASE]

The coverage benchmark's networks (``estimator_accuracy._sim_case``, the same seeds for the same
base), solved once by ``locate``; the replicates' distances each report's bootstrap computed are
kept (``resampling.calibrated`` observed, not changed), so the region of each rule is scored on the
same solve: ``mean`` (the factor before session 8, ``max(1, mean d / rank)``) and ``calibrated``
(what the report serves). The served one is checked against ``covers`` on the reported node.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from benchmarks.estimator_accuracy import _sim_case, coverage_se
from snapd.estimator import locate
from snapd.estimator.batch import resampling
from snapd.estimator.coordinates import relative_frame
from snapd.estimator.uncertainty import CHI2_2_95, covers


def _m2(err: np.ndarray, cov: np.ndarray) -> float:
    try:
        return float(err @ np.linalg.solve(cov, err))
    except np.linalg.LinAlgError:
        return math.inf


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", type=int, nargs="+", default=[30])
    parser.add_argument("--ratios", type=float, nargs="+", default=[1.0, 1.7])
    parser.add_argument("--frames", nargs="+", default=["relative", "absolute"])
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--seed-base", type=int, default=5000)
    args = parser.parse_args()
    seen: list[tuple[np.ndarray, np.ndarray]] = []
    real = resampling.calibrated

    def spy(d: np.ndarray, rank: np.ndarray) -> tuple[np.ndarray, float]:
        seen.append((d, rank))
        return real(d, rank)

    resampling.calibrated = spy  # type: ignore[assignment]
    print(f"seed base {args.seed_base}")
    print(
        f"  {'N':>4s} {'ratio':>5s} {'frame':>9s} {'mean':>6s} {'calib':>6s} {'trial se':>8s} {'tail med':>8s}"
    )
    for n in args.sizes:
        for ratio in args.ratios:
            for frame in args.frames:
                ins: dict[str, list[int]] = {"mean": [], "calibrated": []}
                tot: list[int] = []
                tails: list[float] = []
                for t in range(args.trials):
                    truth, meas, cal, _ = _sim_case(n, ratio, args.seed_base + 1000 * n + t)
                    seen.clear()
                    if frame == "absolute":
                        k = [0, n // 3, 2 * n // 3, n - 1]
                        anchors = {i + 1: (float(truth[i, 0]), float(truth[i, 1])) for i in k}
                        p = locate(meas, cal, anchors=anchors)
                        ref, skip = truth, set(k)
                    else:
                        p = locate(meas, cal)
                        ref, skip = relative_frame(truth, 0, 1, 2).apply(truth), {0, 1}
                    if seen:
                        d, rank = seen[-1]
                        new, tail = real(d, rank)
                        has = rank > 0
                        old = np.ones_like(new)
                        old[has] = np.maximum(1.0, d[:, has].mean(axis=0) / rank[has])
                        tails.append(tail)
                    else:
                        new = old = np.ones(n)
                    hits = {"mean": 0, "calibrated": 0}
                    count = 0
                    for i, node in enumerate(p.nodes):
                        if i in skip or not node.localizable:
                            continue
                        count += 1
                        q = _m2(ref[i] - np.array([node.x, node.y]), np.array(node.cov))
                        if node.mirror is not None:
                            mq = _m2(
                                ref[i] - np.array([node.mirror.x, node.mirror.y]), np.array(node.mirror.cov)
                            )
                            q = min(q, mq)
                        served = covers(node, ref[i])
                        assert served == (q <= CHI2_2_95) or abs(q - CHI2_2_95) < 1e-9
                        hits["calibrated"] += int(served)
                        hits["mean"] += int(q * new[i] / old[i] <= CHI2_2_95)
                    for key in hits:
                        ins[key].append(hits[key])
                    tot.append(count)
                cm, _, _ = coverage_se(ins["mean"], tot)
                cc, _, cse = coverage_se(ins["calibrated"], tot)
                med = float(np.median(tails)) if tails else float("nan")
                print(
                    f"  {n:4d} {ratio:5.1f} {frame:>9s} {cm:6.3f} {cc:6.3f} {cse:8.3f} {med:8.3f}", flush=True
                )


if __name__ == "__main__":
    main()
