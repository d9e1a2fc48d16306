"""`snapd locate` on a multi-channel measurements CSV against GTSAM and single-channel solves.

No real multi-channel recording is in this repository: the files are simulated, lab-2g4's ten
CC2420 sensors at 2.4 GHz (``snapd sim lab-2g4 --measurements M.csv --channels ...``, i.e.
``snapd.sim.offline.round_samples`` with ``channels``), one seed per network (another shadowing
draw). Each network is calibrated on a second draw of the same lab (seed + 1000, the positions
known: a calibration session on another day), with ``fit_calibration``: on all channels (its
per-channel entries included) for the multi-channel solves, and on each channel's samples alone
for that channel's solve. Per network and per frame (anchor-free: RMSE after the best rigid
alignment; 4 anchors, the sensors nearest the room's corners: absolute RMSE of the other 6):

- snapd: ``locate`` on every channel's samples (per link per channel, power average, K-channel
  static sigma);
- GTSAM: Levenberg-Marquardt + Huber on the same channel-combined link means (each direction's
  mean from snapd's reduction, eq. 1 inverted with the same calibration, the two directions
  averaged in log10 d, sigma proportional to d from the K-channel sigma), started from
  classical MDS, the anchors as tight priors (``benchmarks.peers.gtsam_lm``);
- single channels: ``locate`` on each channel alone with that channel's calibration, the median
  of their RMSEs.

Run: ``python -m benchmarks.channels_locate [--seeds 12] [--channels 8] [--polls 1]``. Needs the
``bench`` extra (gtsam).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from benchmarks import bench_extra
from benchmarks.peers import gtsam_lm
from snapd.domain import Sample
from snapd.estimator import Calibration, Measurements, fit_calibration, locate
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.model import CHANNEL_SHARED
from snapd.estimator.starts import classical_mds
from snapd.sim import load_scenario
from snapd.sim.offline import round_samples

SCENARIO = "lab-2g4"
CALIBRATION_SEED = 1000


def anchor_ids(truth: dict[int, tuple[float, float]], area: tuple[float, float]) -> list[int]:
    """The sensors nearest the four corners of the room."""
    corners = [(0.0, 0.0), (area[0], 0.0), (area[0], area[1]), (0.0, area[1])]
    return sorted({min(truth, key=lambda i: math.dist(truth[i], c)) for c in corners})


def combined_ranges(samples: list[Sample], ids: list[int], cal: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """(D, sigma) per pair from snapd's channel-combined link means (both directions in log10 d)."""
    meas = Measurements.from_samples(samples, cal)
    links = links_for(meas, "separate")
    k = links.channel_count().astype(np.float64)
    share = np.where(k > 1, CHANNEL_SHARED + (1.0 - CHANNEL_SHARED) / k, 1.0)
    index = {int(node): ids.index(int(node)) for node in meas.node_ids}
    n = len(ids)
    logd, count, sig = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    for t, r, mean, s in zip(links.tx, links.rx, links.mean, share, strict=True):
        i, j = index[int(meas.node_ids[t])], index[int(meas.node_ids[r])]
        v = (float(mean) - cal.c) / cal.a
        for a, b in ((i, j), (j, i)):
            logd[a, b] += v
            count[a, b] += 1
            sig[a, b] = cal.sigma_db * math.sqrt(float(s))
    D = np.where(count > 0, 10.0 ** (logd / np.maximum(count, 1)), 0.0)
    return D, D * sig * math.log(10.0) / abs(cal.a)


def score(
    xy: dict[int, tuple[float, float]], truth: dict[int, tuple[float, float]], anchors: list[int]
) -> float:
    ids = sorted(truth)
    if not anchors:
        return aligned_rmse(np.array([xy[i] for i in ids]), np.array([truth[i] for i in ids]))
    err = [math.dist(xy[i], truth[i]) for i in ids if i not in anchors]
    return float(np.sqrt(np.mean(np.square(err))))


def one_network(seed: int, channels: tuple[int, ...], polls: int) -> dict[str, list[float]]:
    sc = load_scenario(SCENARIO)
    truth = {n.id: (n.x, n.y) for n in sc.nodes}
    ids = sorted(truth)
    samples = round_samples(sc, polls=polls, seed=seed, channels=channels)
    session = round_samples(sc, polls=polls, seed=CALIBRATION_SEED + seed, channels=channels)
    cal = fit_calibration(session, truth).calibration
    per_channel = {
        ch: fit_calibration([s for s in session if s.channel == ch], truth).calibration for ch in channels
    }
    out: dict[str, list[float]] = {}
    for frame, anchors in (("free", []), ("anchors", anchor_ids(truth, sc.area))):
        given = {i: truth[i] for i in anchors}
        snapd = locate(samples, cal, anchors=given).xy()
        D, sigma = combined_ranges(samples, ids, cal)
        start = classical_mds(D)
        anchor_idx = {ids.index(i): xy for i, xy in given.items()}
        g = gtsam_lm(D, sigma, start, huber=True, anchors=anchor_idx or None)
        gtsam_xy = {i: (float(g[k, 0]), float(g[k, 1])) for k, i in enumerate(ids)}
        singles = [
            score(
                locate([s for s in samples if s.channel == ch], per_channel[ch], anchors=given).xy(),
                truth,
                anchors,
            )
            for ch in channels
        ]
        out[f"{frame} snapd"] = [score(snapd, truth, anchors)]
        out[f"{frame} gtsam"] = [score(gtsam_xy, truth, anchors)]
        out[f"{frame} single median"] = [float(np.median(singles))]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.channels_locate")
    parser.add_argument("--seeds", type=int, default=12)
    parser.add_argument("--channels", type=int, default=8, help="how many of the scenario's channels")
    parser.add_argument("--polls", type=int, default=1, help="polls per link per channel")
    args = parser.parse_args(argv)
    if bench_extra.missing("gtsam"):
        return 0
    channels = load_scenario(SCENARIO).channels[: args.channels]
    t0 = time.perf_counter()
    rows: dict[str, list[float]] = {}
    for seed in range(1, args.seeds + 1):
        for key, value in one_network(seed, channels, args.polls).items():
            rows.setdefault(key, []).extend(value)
    print(
        f"{SCENARIO}, channels {','.join(map(str, channels))}, {args.polls} poll(s) each, {args.seeds} seeds"
    )
    for frame in ("free", "anchors"):
        mine = np.array(rows[f"{frame} snapd"])
        for peer in ("gtsam", "single median"):
            other = np.array(rows[f"{frame} {peer}"])
            diff = mine - other
            print(
                f"{frame:8s} snapd {mine.mean():.3f} m  {peer:14s} {other.mean():.3f} m  "
                f"change {100 * (mine.mean() / other.mean() - 1):+.1f} %  paired diff {diff.mean():+.3f}"
                f" +- {diff.std(ddof=1) / math.sqrt(diff.size):.3f} m, snapd better in {int((diff < 0).sum())}/{diff.size}"
            )
    print(f"wall {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
