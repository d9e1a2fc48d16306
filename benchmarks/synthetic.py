"""Synthetic sensor networks where the model holds: static log-normal shadowing (a benchmark and
test utility, not product code; the daemon's simulator is ``snapd.sim``).

A network is N sensors uniformly in a square at a given density; pairs within a radius chosen for
the requested average degree are linked (all pairs when ``degree`` is None). Every pair gets one
static shadowing draw ``X ~ N(0, sigma_db^2)`` shared by both directions; every sample adds fast
fading ``N(0, sigma_fast_db^2)``. RSSI = ``c + a log10 d + X + fast`` with ``a = -10 n_p``.
Samples come as a round delivers them: each sensor active in turn polls each neighbour ``polls``
times; one exchange measures both directions (so each direction of a pair gets 2 x polls samples).

    python -m benchmarks.synthetic N DEGREE OUT_DIR   # writes measurements.csv, positions.csv, calibration.toml
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from snapd.domain import Sample
from snapd.estimator import Calibration
from snapd.formats import positions_rows, write_calibration_toml, write_measurements_csv, write_positions_csv


@dataclass(frozen=True, slots=True)
class Network:
    """A synthetic network: truth, samples and the calibration that generated them."""

    positions: dict[int, tuple[float, float]]
    samples: list[Sample]
    exchanges: list[tuple[Sample, Sample]]  # (peer -> active, active -> peer), in round order
    calibration: Calibration
    pairs: list[tuple[int, int]]
    shadowing_db: dict[tuple[int, int], float]

    @property
    def degree(self) -> float:
        return 2.0 * len(self.pairs) / len(self.positions)


def make_network(
    n: int,
    *,
    degree: float | None = None,
    spacing_m: float = 5.0,
    n_p: float = 2.3,
    sigma_db: float = 3.92,
    sigma_over_np: float | None = None,
    c: float = -37.7,
    sigma_fast_db: float = 0.0,
    polls: int = 1,
    seed: int = 0,
    positions: dict[int, tuple[float, float]] | None = None,
) -> Network:
    """A network of ``n`` sensors (ids 1..n) about ``spacing_m`` apart; see the module docstring.

    ``sigma_over_np`` (the channel's difficulty, docs/estimation.md) overrides ``sigma_db`` with
    ``sigma_over_np * n_p``.
    """
    rng = np.random.default_rng(seed)
    if sigma_over_np is not None:
        sigma_db = sigma_over_np * n_p
    if positions is None:
        side = math.sqrt(n) * spacing_m
        pts = rng.uniform(0.0, side, size=(n, 2))
        positions = {k + 1: (float(x), float(y)) for k, (x, y) in enumerate(pts)}
    ids = sorted(positions)
    pts = np.array([positions[i] for i in ids])
    if degree is None:
        pairs = [(ids[i], ids[j]) for i in range(len(ids)) for j in range(i + 1, len(ids))]
    else:
        density = len(ids) / float(np.prod(np.ptp(pts, axis=0)))
        # 1.1: sensors near the border have fewer neighbours than the interior's pi r^2 density.
        radius = 1.1 * math.sqrt(degree / (math.pi * density))
        found = cKDTree(pts).query_pairs(radius, output_type="ndarray")
        pairs = sorted((ids[int(i)], ids[int(j)]) for i, j in found)
    a = -10.0 * n_p
    shadow = {p: float(rng.normal(0.0, sigma_db)) for p in pairs}
    neighbours: dict[int, list[int]] = {i: [] for i in ids}
    for u, v in pairs:
        neighbours[u].append(v)
        neighbours[v].append(u)
    exchanges: list[tuple[Sample, Sample]] = []
    for active in ids:
        for peer in sorted(neighbours[active]):
            pair = (min(active, peer), max(active, peer))
            d = max(math.dist(positions[active], positions[peer]), 0.05)
            mean = c + a * math.log10(d) + shadow[pair]
            for seq in range(polls):
                f1, f2 = rng.normal(0.0, sigma_fast_db, 2) if sigma_fast_db else (0.0, 0.0)
                exchanges.append(
                    (
                        Sample(tx=peer, rx=active, rssi=mean + float(f1), seq=seq, round=active),
                        Sample(tx=active, rx=peer, rssi=mean + float(f2), seq=seq, round=active),
                    )
                )
    samples = [s for pair_samples in exchanges for s in pair_samples]
    cal = Calibration(unit="dbm", a=a, b=1.0, c=c, sigma_db=sigma_db)
    return Network(
        positions=dict(positions),
        samples=samples,
        exchanges=exchanges,
        calibration=cal,
        pairs=pairs,
        shadowing_db=shadow,
    )


def reports(network: Network, *, exchanges_per_report: int = 3) -> Iterator[list[Sample]]:
    """The samples as RSSI_REPORTs deliver them: consecutive exchanges of one active sensor, three
    to a report (both directions of each exchange)."""
    batch: list[Sample] = []
    active: int | None = None
    for into_active, from_active in network.exchanges:
        if batch and (into_active.rx != active or len(batch) >= 2 * exchanges_per_report):
            yield batch
            batch = []
        active = into_active.rx
        batch += [into_active, from_active]
    if batch:
        yield batch


def write_network(network: Network, folder: Path) -> None:
    """measurements.csv, positions.csv and calibration.toml into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    write_measurements_csv(folder / "measurements.csv", network.samples)
    write_positions_csv(folder / "positions.csv", positions_rows(network.positions))
    write_calibration_toml(folder / "calibration.toml", network.calibration, comment="synthetic network")


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        sys.stderr.write("usage: python -m benchmarks.synthetic N DEGREE OUT_DIR\n")
        return 2
    net = make_network(int(argv[0]), degree=float(argv[1]), seed=1)
    write_network(net, Path(argv[2]))
    print(f"{len(net.positions)} sensors, {len(net.pairs)} pairs, degree {net.degree:.1f} -> {argv[2]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
