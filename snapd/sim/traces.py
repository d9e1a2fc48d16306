"""Fit the simulator's temporal statistics to real Mica2 (CC1000) RSSI traces.

The traces are CRAWDAD umich/rss (``dataLinear.mat``, not in the repository: see ``TRACES``): 182
directed links, one raw reading per link every 0.5 s for about 30 minutes, 0 where nothing was
received. Their row-to-link mapping is unknown, so only per-link temporal statistics are fitted:

- spread: the standard deviation of a link's readings about its own median (pooled over links),
- correlation over time: the autocorrelation of those fluctuations, fitted by exp(-lag / tau),
- bursts of loss: the fraction of missing samples and the mean length of a run of them
  (a two-state Gilbert-Elliott chain has the same two figures).

The readings are 8-bit; we take them as the CC1000's 10-bit RSSI ADC value shifted right by two
at a 3 V supply, so one count is 4 * 3 / 1024 V * 51.3 dB/V ~ 0.60 dB (an assumption, stated in
docs/simulator.md). The data set is read from where it lies, never copied into the repository.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

TRACE_PATH = Path(
    os.environ.get(
        "SNAPD_MICA2_TRACES",
        Path(__file__).resolve().parents[3] / "shared" / "data" / "umich-mica2-rss" / "dataLinear.mat",
    )
)
"""Where the traces lie: ``$SNAPD_MICA2_TRACES``, else the team's copy beside the checkout."""
SAMPLE_PERIOD_S = 0.5
DB_PER_COUNT = 4 * 3.0 / 1024 * 51.3


@dataclass(frozen=True, slots=True)
class TraceFit:
    """Temporal statistics of RSSI on static links (decibels and seconds)."""

    links: int
    spread_db: float
    """Pooled standard deviation of a link's readings about its own median."""
    fast_weight: float
    """Share of the variance in the fast component; the rest is the slow drift."""
    fast_tau_s: float
    slow_tau_s: float
    """autocorrelation(lag) ~ w exp(-lag / fast_tau_s) + (1 - w) exp(-lag / slow_tau_s)."""
    loss_fraction: float
    """Fraction of samples with nothing received (after each link's first reading)."""
    mean_loss_burst: float
    """Mean length, in samples, of a run of missing samples (0 when none is missing)."""
    mean_hold: float
    """Mean number of samples a reading stays unchanged (the traces hold values)."""
    autocorrelation: tuple[float, ...]
    """Pooled autocorrelation at lags 0, 1, 2, ... samples."""

    @property
    def fast_db(self) -> float:
        return self.spread_db * math.sqrt(self.fast_weight)

    @property
    def slow_db(self) -> float:
        return self.spread_db * math.sqrt(1.0 - self.fast_weight)


def load_traces(path: str | Path = TRACE_PATH) -> npt.NDArray[np.float64]:
    """The raw readings, links x samples, as floats (0 = nothing received)."""
    from scipy.io import loadmat

    data = loadmat(str(path))["dataLinear"]
    return np.asarray(data, dtype=np.float64)


def _runs(flags: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Lengths of the runs of True in ``flags``."""
    padded = np.concatenate(([False], flags, [False])).astype(np.int8)
    edges = np.flatnonzero(np.diff(padded))
    return (edges[1::2] - edges[::2]).astype(np.int64)


def fit_traces(data: npt.NDArray[np.float64], *, max_lag: int = 600) -> TraceFit:
    """Fit spread, the two correlation times and loss bursts to ``data`` (links x samples, 0 = lost).

    Missing samples are left out of the spread and count as zero deviation in the
    autocorrelation (they are rare on real links, and absent from the umich traces).
    """
    from scipy.optimize import curve_fit

    acf_sum = np.zeros(max_lag + 1)
    acf_n = np.zeros(max_lag + 1)
    sq_sum = 0.0
    n_vals = 0
    lost = 0
    total = 0
    loss_runs: list[npt.NDArray[np.int64]] = []
    holds: list[npt.NDArray[np.int64]] = []
    links = 0
    for row in data:
        heard = np.flatnonzero(row > 0)
        if heard.size < 2 * max_lag:
            continue
        links += 1
        row = row[heard[0] :]
        received = row > 0
        lost += int((~received).sum())
        total += row.size
        loss_runs.append(_runs(~received))
        holds.append(_runs(np.diff(row) == 0) + 1)
        dev = np.where(received, row - np.median(row[received]), 0.0) * DB_PER_COUNT
        sq_sum += float((dev[received] ** 2).sum())
        n_vals += int(received.sum())
        centred = np.where(received, dev - dev[received].mean(), 0.0)
        spectrum = np.fft.rfft(centred, 2 * centred.size)
        acf_sum += np.fft.irfft(spectrum * np.conj(spectrum))[: max_lag + 1]
        acf_n += np.arange(centred.size, centred.size - max_lag - 1, -1)
    if links == 0:
        raise ValueError(f"no link in the traces has the {2 * max_lag} samples needed to fit")
    acf = acf_sum / acf_n
    acf = acf / acf[0]
    lag_s = np.arange(max_lag + 1) * SAMPLE_PERIOD_S

    def model(t: npt.NDArray[np.float64], w: float, t1: float, t2: float) -> npt.NDArray[np.float64]:
        return w * np.exp(-t / t1) + (1.0 - w) * np.exp(-t / t2)

    params, _ = curve_fit(
        model, lag_s, acf, p0=(0.4, 5.0, 200.0), bounds=((0.0, 0.1, 1.0), (1.0, 200.0, 1e5))
    )
    w, t1, t2 = (float(v) for v in params)
    runs = np.concatenate(loss_runs)
    hold = np.concatenate(holds)
    return TraceFit(
        links=links,
        spread_db=math.sqrt(sq_sum / n_vals),
        fast_weight=w,
        fast_tau_s=t1,
        slow_tau_s=t2,
        loss_fraction=lost / total,
        mean_loss_burst=float(runs.mean()) if runs.size else 0.0,
        mean_hold=float(hold.mean()) if hold.size else 1.0,
        autocorrelation=tuple(float(v) for v in acf),
    )
