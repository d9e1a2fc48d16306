"""Synthetic RSS data from the model itself: for tests, benchmarks and planning a deployment.

Static log-normal shadowing (one draw per unordered pair, shared by both directions, as the
channel is reciprocal) plus fast fading per sample; optional per-node transmit offsets.
"""

from __future__ import annotations

import numpy as np

from snapd.estimator.model import FloatArray, Measurements


def random_layout(n: int, side_m: float, rng: np.random.Generator) -> FloatArray:
    """``n`` positions uniform in a ``side_m`` square, no two closer than 0.5 m (rejection)."""
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(0.0, side_m, 2)
        if all(float(np.hypot(*(p - q))) >= 0.5 for q in pts[-200:]):
            pts.append(p)
    return np.array(pts)


def simulate(
    positions: FloatArray,
    *,
    a: float,
    c: float,
    sigma_db: float,
    rng: np.random.Generator,
    samples: int = 1,
    sigma_fast_db: float = 0.0,
    tx_offset_db: FloatArray | None = None,
    max_range_m: float | None = None,
    directed: bool = True,
) -> Measurements:
    """Measurements of every pair within ``max_range_m`` (all pairs when None).

    Node ids are 1..n in the order of ``positions``. Each pair gets one static shadowing draw
    (std ``sigma_db``); each of ``samples`` readings per direction adds fast fading (std
    ``sigma_fast_db``). With ``directed`` both directions are measured, else only i -> j, i < j.
    """
    n = positions.shape[0]
    i, j = np.triu_indices(n, 1)
    d = np.hypot(*(positions[i] - positions[j]).T)
    if max_range_m is not None:
        keep = d <= max_range_m
        i, j, d = i[keep], j[keep], d[keep]
    static = rng.normal(0.0, sigma_db, d.shape[0])
    mean = c + a * np.log10(d) + static
    offs = np.zeros(n) if tx_offset_db is None else np.asarray(tx_offset_db, dtype=np.float64)
    tx_l = [i] + ([j] if directed else [])
    rx_l = [j] + ([i] if directed else [])
    mean_l = [mean + offs[i]] + ([mean + offs[j]] if directed else [])
    tx = np.concatenate(tx_l)
    rx = np.concatenate(rx_l)
    mu = np.concatenate(mean_l)
    tx = np.repeat(tx, samples)
    rx = np.repeat(rx, samples)
    rssi = np.repeat(mu, samples) + rng.normal(0.0, sigma_fast_db, tx.shape[0]) * (sigma_fast_db > 0)
    return Measurements.from_arrays(tx + 1, rx + 1, rssi, nodes=range(1, n + 1))
