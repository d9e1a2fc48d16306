"""Per-sensor offsets whose two sides move together (an antenna's gain) against the offsets rule.

    python -m benchmarks.reciprocal_gains [--seeds K] [--cases G:E ...] [--modes auto on off]

A sensor's transmit and receive offsets are ``t_i = g_i + e_i`` and ``r_i = g_i + f_i``: a gain
``g`` shared by both sides (reciprocal: an antenna's, an enclosure's) with std G, and independent
parts ``e``, ``f`` (a radio's output power, its receiver's gain) with std E each. The pairs' two
directions measure only ``t_i - r_i = e_i - f_i``; the positions see ``t_i + r_i``. The network:
30 sensors uniform in a 16 x 16 m square, every pair, n_p 2.3, c -40 dBm, static shadowing
3.9 dB per pair (shared by both directions), three samples a direction with 1 dB fast fading;
the generating calibration handed over. One row per case: the mean aligned RMSE (m, with
reflection) over ``--seeds`` draws for each ``offsets`` mode, and how many draws kept the offsets
in the positions. Seeded: the same command prints the same table.

Rebuilt from the description of the lead's scratch script of session 7 (docs/benchmarks.md, "The
rule's known cost"): the same network and cases, not the same random draws.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from snapd.estimator import Calibration, LocateOptions
from snapd.estimator.batch import pipeline
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.model import Measurements

N = 30
SIDE_M = 16.0
N_P = 2.3
C_DB = -40.0
SIGMA_DB = 3.9
SAMPLES = 3
SIGMA_FAST_DB = 1.0
# (G, E): the shared gain's std and each independent part's std, dB.
CASES = ((3.0, 0.7), (2.0, 0.5), (1.5, 1.0), (0.0, 1.0))
MODES = ("auto", "on", "off")


@dataclass(frozen=True, slots=True)
class Draw:
    """One simulated network: its truth, measurements and calibration."""

    truth: np.ndarray  # (N, 2), node ids 1..N in this order
    measurements: Measurements
    calibration: Calibration


def draw(gain_db: float, independent_db: float, seed: int) -> Draw:
    """One network with reciprocal gains of std ``gain_db`` and independent parts of std
    ``independent_db`` on each side (see the module docstring)."""
    rng = np.random.default_rng([seed, round(100 * gain_db), round(100 * independent_db)])
    xy = rng.uniform(0.0, SIDE_M, (N, 2))
    g = rng.normal(0.0, gain_db, N)
    t = g + rng.normal(0.0, independent_db, N)
    r = g + rng.normal(0.0, independent_db, N)
    i, j = np.triu_indices(N, 1)
    d = np.maximum(np.hypot(*(xy[i] - xy[j]).T), 0.3)
    static = rng.normal(0.0, SIGMA_DB, d.shape[0])
    mean = C_DB - 10.0 * N_P * np.log10(d) + static
    tx = np.concatenate([i, j])
    rx = np.concatenate([j, i])
    mu = np.concatenate([mean, mean]) + t[tx] + r[rx]
    tx, rx, mu = np.repeat(tx, SAMPLES), np.repeat(rx, SAMPLES), np.repeat(mu, SAMPLES)
    rssi = mu + rng.normal(0.0, SIGMA_FAST_DB, mu.shape[0])
    meas = Measurements.from_arrays(tx + 1, rx + 1, rssi, nodes=range(1, N + 1))
    cal = Calibration(unit="dbm", a=-10.0 * N_P, b=1.0, c=C_DB, sigma_db=SIGMA_DB)
    return Draw(xy, meas, cal)


def solve(case: Draw, mode: str) -> tuple[float, bool]:
    """The aligned RMSE (m) of the batch solve with ``offsets = mode`` and whether the positions
    kept the offsets (``pipeline.fit``, the solve ``snapd locate`` reports)."""
    opts = LocateOptions(covariance=False, offsets=mode)  # type: ignore[arg-type]
    out = pipeline.fit(case.measurements, case.calibration, {}, opts)
    return aligned_rmse(out.result.positions, case.truth), bool(out.problem.offsets)


def _case(text: str) -> tuple[float, float]:
    g, _, e = text.partition(":")
    return float(g), float(e)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--seeds", type=int, default=8, help="draws per case (default 8)")
    parser.add_argument(
        "--cases", nargs="+", type=_case, help="G:E pairs in dB (default: 3:0.7 2:0.5 1.5:1 0:1)"
    )
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    args = parser.parse_args(argv)
    cases = args.cases or list(CASES)
    head = " | ".join(f"{m:>13s}" for m in args.modes)
    print(f"{'G dB':>5s} {'E dB':>5s} | {head} | (mean aligned RMSE m, offsets kept / draws)")
    t0 = time.process_time()
    for gain, indep in cases:
        cells = []
        for mode in args.modes:
            runs = [solve(draw(gain, indep, s), mode) for s in range(1, args.seeds + 1)]
            mean = float(np.mean([e for e, _ in runs])) if runs else math.nan
            kept = sum(k for _, k in runs)
            cells.append(f"{mean:7.3f} {kept:2d}/{len(runs):<2d}")
        print(f"{gain:5.1f} {indep:5.1f} | {' | '.join(cells)}", flush=True)
    print(f"CPU {time.process_time() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
