"""Self-calibration (``LocateOptions.calibrate``): RMSE with and without it, right and wrong
calibrations, anchored and anchor-free, on the real data sets and on simulations.

    python -m benchmarks.self_calibration [--seeds N] [--only patwari44|utah-rti28|sim]

Calibrations handed to the solve: "right" (a free least-squares fit of the data on the true
distances, ``fit_calibration(robust=False)``), "a-20% c+5" (a times 0.8, c 5 dB higher) and
"a+20% c-5". Anchored: the 4 corners as anchors, absolute RMSE of the others; anchor-free: RMSE
after the best rigid alignment (with reflection), so a wrong c (which sets the scale anchor-free)
counts. Simulation: 20 sensors uniform in a 15 m square, all pairs, the model's own channel
(a = -25, c = -40 dBm, sigma 4 dB, 5 samples per direction with 1.5 dB fast fading), anchors the
four sensors nearest the square's corners; the mean RMSE over the seeds. Per row: RMSE off / auto /
on, the refined a (and c) of "auto", and whether the check warned with "off". One BLAS thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace

import numpy as np

from benchmarks.shared_data import shared_data
from snapd.domain import Sample
from snapd.estimator import Calibrate, Calibration, LocateOptions, Measurements, fit_calibration, locate
from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.synthetic import random_layout, simulate
from snapd.formats import read_measurements_csv, read_positions_csv

CORNERS = {"patwari44": (1, 11, 36, 44), "utah-rti28": (1, 8, 15, 22)}
MODES: tuple[Calibrate, ...] = ("off", "auto", "on")
SIM_A, SIM_C, SIM_SIGMA = -25.0, -40.0, 4.0


def variants(right: Calibration) -> list[tuple[str, Calibration]]:
    return [
        ("right", right),
        ("a-20% c+5", replace(right, a=right.a * 0.8, c=right.c + 5.0)),
        ("a+20% c-5", replace(right, a=right.a * 1.2, c=right.c - 5.0)),
    ]


@dataclass
class Cell:
    rmse: dict[str, list[float]]
    refined: list[str]
    warned: int = 0
    runs: int = 0


def score(
    xy: Mapping[int, tuple[float, float]], truth: Mapping[int, tuple[float, float]], anchors: Iterable[int]
) -> float:
    fixed = set(anchors)
    ids = sorted(truth)
    if fixed:
        err = [math.dist(xy[i], truth[i]) for i in ids if i not in fixed]
        return float(np.sqrt(np.mean(np.square(err))))
    return aligned_rmse(np.array([xy[i] for i in ids]), np.array([truth[i] for i in ids]))


def run_case(
    cell: Cell,
    data: Measurements | list[Sample],
    cal: Calibration,
    truth: Mapping[int, tuple[float, float]],
    anchor_ids: tuple[int, ...],
) -> None:
    anchors = {i: truth[i] for i in anchor_ids}
    cell.runs += 1
    for mode in MODES:
        p = locate(data, cal, anchors=anchors or None, options=LocateOptions(calibrate=mode))
        cell.rmse.setdefault(mode, []).append(score(p.xy(), truth, anchor_ids))
        ref = p.info.get("calibration_refined", {})
        if mode == "off" and p.info.get("warnings"):
            cell.warned += 1
        if mode == "auto" and ref.get("refined"):
            text = f"a {ref['a']:.1f}"
            if "c" in ref.get("refined", []):
                text += f" c {ref['c']:.1f}"
            cell.refined.append(text)


def print_row(data: str, label: str, frame: str, cell: Cell) -> None:
    means = {m: float(np.mean(v)) for m, v in cell.rmse.items()}
    refined = "; ".join(cell.refined[:2]) + (" ..." if len(cell.refined) > 2 else "")
    print(
        f"{data:11s} {label:10s} {frame:11s} {means['off']:6.2f} {means['auto']:6.2f} {means['on']:6.2f}"
        f"  {cell.warned}/{cell.runs:<3d}  {len(cell.refined)}/{cell.runs} {refined}",
        flush=True,
    )


def real(name: str) -> None:
    folder = shared_data() / name
    if not (folder / "measurements.csv").is_file():
        print(f"{name}: skipped, no data at {folder}")
        return
    samples = read_measurements_csv(folder / "measurements.csv")
    truth = read_positions_csv(folder / "positions.csv")
    right = fit_calibration(samples, truth, robust=False).calibration
    print(f"# {name}: right = a {right.a:.2f}, c {right.c:.2f} dBm, sigma {right.sigma_db:.2f} dB")
    for label, cal in variants(right):
        for frame, anchor_ids in (("anchor-free", ()), ("4 anchors", CORNERS[name])):
            cell = Cell({}, [])
            run_case(cell, samples, cal, truth, anchor_ids)
            print_row(name, label, frame, cell)


def sim(seeds: int) -> None:
    right = Calibration(a=SIM_A, c=SIM_C, sigma_db=SIM_SIGMA)
    for label, cal in variants(right):
        for frame in ("anchor-free", "4 anchors"):
            cell = Cell({}, [])
            for seed in range(1, seeds + 1):
                rng = np.random.default_rng(seed)
                xy = random_layout(20, 15.0, rng)
                meas = simulate(
                    xy, a=SIM_A, c=SIM_C, sigma_db=SIM_SIGMA, rng=rng, samples=5, sigma_fast_db=1.5
                )
                truth = {k + 1: (float(x), float(y)) for k, (x, y) in enumerate(xy)}
                anchor_ids: tuple[int, ...] = ()
                if frame == "4 anchors":
                    corners = np.array([[0.0, 0.0], [15.0, 0.0], [0.0, 15.0], [15.0, 15.0]])
                    anchor_ids = tuple(int(np.argmin(np.hypot(*(xy - q).T))) + 1 for q in corners)
                run_case(cell, meas, cal, truth, anchor_ids)
            print_row("sim-20", label, frame, cell)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.self_calibration")
    parser.add_argument("--seeds", type=int, default=10, help="simulated networks per row")
    parser.add_argument("--only", choices=("patwari44", "utah-rti28", "sim"))
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    print(
        f"{'data':11s} {'handed':10s} {'frame':11s} {'off':>6s} {'auto':>6s} {'on':>6s}  warned  refined (auto)"
    )
    for name in ("patwari44", "utah-rti28"):
        if args.only in (None, name):
            real(name)
    if args.only in (None, "sim"):
        sim(args.seeds)
    print(f"# {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
