"""Per-link running statistics for the recursive estimator, and the small geometric helpers it needs.

A ``LinkBook`` keeps, for every link, the running mean of its samples (in dB), their count, and
what the filter has already been told about it (``used_count``, ``used_mean``). ``increment``
turns the difference into one pseudo-measurement so that the filter, summed over increments,
holds each link at ``var_k = static_var + fast_var / k`` (see ``recursive.estimator``).

Samples on several radio channels are reduced as the batch solve reduces them
(``model.group_links``): a running mean per (link, channel), the link's mean the power average
of its channels' means, and its static variance lowered with the number K of its channels,
``static_var (CHANNEL_SHARED + (1 - CHANNEL_SHARED) / K)`` (``channel_factor``); so the daemon's
streaming positions and its final batch treat channels alike.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from snapd.estimator.calibration import Calibration
from snapd.estimator.model import (
    CHANNEL_SHARED,
    FloatArray,
    Links,
    MeasurementError,
    RepeatKey,
    SampleLike,
    _to_unit,
    channel_offsets,
    link_channel,
    repeat_key,
)

LinkKey = tuple[int, int]


@dataclass(slots=True)
class LinkStat:
    count: int = 0
    mean: float = 0.0
    used_count: int = 0
    used_mean: float = 0.0
    latest: float = 0.0  # the last value (links of moving sensors are not pooled)
    weight: float = 1.0  # Huber's IRLS weight from the last relinearization (variance / weight)
    # With channels: (count, mean in dB) per channel label; ``mean`` is then their power average.
    by_channel: dict[int, tuple[int, float]] = field(default_factory=dict)
    used_channels: int = 1  # K when the filter was last told about this link

    @property
    def channels(self) -> int:
        """On how many channels this link was measured (1 without channel labels)."""
        return max(len(self.by_channel), 1)


def channel_factor(channels: int) -> float:
    """The share of the single-channel static variance left in a link measured on ``channels``
    channels (``batch.solver.rss_sigma``'s rule): 1 for one channel."""
    if channels <= 1:
        return 1.0
    return CHANNEL_SHARED + (1.0 - CHANNEL_SHARED) / channels


def power_mean(means: Iterable[float]) -> float:
    """The power (mW) average of dB values, in dB: ``model.group_links``'s channel combination."""
    values = list(means)
    top = max(values)
    return top + 10.0 * math.log10(sum(10.0 ** ((v - top) / 10.0) for v in values) / len(values))


class LinkBook:
    """Running statistics per link, adjacency, and eq. 1's channel per link (cached)."""

    def __init__(
        self, calibration: Calibration, *, symmetric: bool, static_var: float, fast_var: float
    ) -> None:
        self.calibration = calibration
        self.symmetric = symmetric
        self.static_var = static_var
        self.fast_var = fast_var
        self.nodes: set[int] = set()
        self._adj: dict[int, set[int]] = {}
        self._stats: dict[LinkKey, LinkStat] = {}
        self._channels: dict[LinkKey, tuple[float, float]] = {}

    @property
    def size(self) -> int:
        """Number of links seen."""
        return len(self._stats)

    def key(self, tx: int, rx: int) -> LinkKey:
        """The link a sample tx -> rx belongs to: the unordered pair (merge) or the direction."""
        return (min(tx, rx), max(tx, rx)) if self.symmetric else (tx, rx)

    @staticmethod
    def pair(u: int, v: int) -> LinkKey:
        return (min(u, v), max(u, v))

    def keys_of_pair(self, pair: LinkKey) -> list[LinkKey]:
        if self.symmetric:
            return [pair] if pair in self._stats else []
        return [k for k in (pair, (pair[1], pair[0])) if k in self._stats]

    def see(self, tx: int, rx: int) -> None:
        """Record that tx and rx are linked, without pooling a value (moving sensors)."""
        self.nodes.update((tx, rx))
        self._adj.setdefault(tx, set()).add(rx)
        self._adj.setdefault(rx, set()).add(tx)

    def latest(self, key: LinkKey, value: float) -> None:
        self._stats.setdefault(key, LinkStat()).latest = value

    def add(self, key: LinkKey, value: float, tx: int, rx: int, channel: int = 0) -> None:
        """One sample into its link's running mean (``channel`` 0: none recorded). A link whose
        samples carry channel labels keeps a mean per channel and their power average."""
        stat = self._stats.get(key)
        if stat is None:  # not ``setdefault``: a LinkStat (and its dict) per sample otherwise
            stat = self._stats[key] = LinkStat()
            self.see(tx, rx)  # a known link's ends are seen already (``latest`` follows a ``see``)
        stat.count += 1
        stat.latest = value
        if channel <= 0 and not stat.by_channel:
            stat.mean += (value - stat.mean) / stat.count
            return
        if not stat.by_channel and stat.count > 1:
            # Earlier samples without a label: they count as one channel of their own (label 0).
            stat.by_channel[0] = (stat.count - 1, stat.mean)
        count, mean = stat.by_channel.get(channel, (0, 0.0))
        count += 1
        stat.by_channel[channel] = (count, mean + (value - mean) / count)
        stat.mean = power_mean(m for _, m in stat.by_channel.values())

    def neighbours(self, node: int) -> set[int]:
        return self._adj.get(node, set())

    def variance(self, count: int, weight: float = 1.0, channels: int = 1) -> float:
        """Variance of a link mean over ``count`` samples on ``channels`` channels: the static
        floor (lowered with the channels, ``channel_factor``) plus the fast part / k, divided by
        the link's robust (IRLS) weight."""
        return (self.static_var * channel_factor(channels) + self.fast_var / count) / weight

    def set_weights(self, keys: list[LinkKey], weights: FloatArray) -> None:
        """The IRLS weights of a relinearization that rebuilt the covariance (the increments that
        follow must be taken at the weight the covariance holds, or they would not telescope)."""
        for key, w in zip(keys, weights.tolist(), strict=True):
            self._stats[key].weight = float(w)

    def increment(self, key: LinkKey) -> tuple[float, float] | None:
        """The pseudo-measurement (value, variance) that brings the filter up to this link's stats.

        None when there is nothing new (or nothing left to learn: without fast fading, further
        samples of a link add no information). Marks the link as used.
        """
        stat = self._stats.get(key)
        if stat is None or stat.count == stat.used_count:
            return None
        w_new = 1.0 / self.variance(stat.count, stat.weight, stat.channels)
        w_old = (
            1.0 / self.variance(stat.used_count, stat.weight, stat.used_channels) if stat.used_count else 0.0
        )
        dw = w_new - w_old
        if dw <= 1e-12 * w_new:
            return None
        value = (w_new * stat.mean - w_old * stat.used_mean) / dw
        stat.used_count, stat.used_mean, stat.used_channels = stat.count, stat.mean, stat.channels
        return value, 1.0 / dw

    def static_links(
        self, index: Mapping[int, int], *, mark: bool = True
    ) -> tuple[list[LinkKey], FloatArray, FloatArray]:
        """Every pooled link between two sensors in ``index``: keys, means, variances (unweighted);
        with ``mark`` they count as used (the caller's covariance now holds them)."""
        keys = [k for k, s in self._stats.items() if s.count and k[0] in index and k[1] in index]
        means = np.array([self._stats[k].mean for k in keys])
        var = np.array([self.variance(self._stats[k].count, channels=self._stats[k].channels) for k in keys])
        if mark:
            for k in keys:
                s = self._stats[k]
                s.used_count, s.used_mean, s.used_channels = s.count, s.mean, s.channels
        return keys, means, var

    def channel(self, key: LinkKey) -> tuple[float, float]:
        """``(a, c)`` of eq. 1 for this link (per-sensor calibration entries, symmetric averaging)."""
        cached = self._channels.get(key)
        if cached is not None:
            return cached
        cal = self.calibration
        if not cal.nodes:  # one channel for every link: eq. 1 with b folded into c
            if cal.a == 0.0:
                raise MeasurementError("calibration a = 0 means RSSI does not depend on distance")
            value = (float(cal.a), float(cal.c + cal.a * math.log10(cal.b)))
            self._channels[key] = value
            return value
        ids = np.array(sorted(key), dtype=np.int64)
        tx, rx = (0, 1) if key[0] < key[1] else (1, 0)
        links = Links(
            n_nodes=2,
            tx=np.array([tx], dtype=np.intp),
            rx=np.array([rx], dtype=np.intp),
            mean=np.zeros(1),
            count=np.ones(1, dtype=np.int64),
            spread=np.zeros(1),
            symmetric=np.array([self.symmetric]),
        )
        ch = link_channel(links, self.calibration, ids)
        value = (float(ch.a[0]), float(ch.c[0]))
        self._channels[key] = value
        return value

    def pair_range(self, u: int, v: int) -> float:
        """The distance of one unordered pair: eq. 1 inverted, both directions averaged in log10 d."""
        logs = []
        for key in self.keys_of_pair(self.pair(u, v)):
            stat = self._stats[key]
            a, c = self.channel(key)
            logs.append(((stat.mean if stat.count else stat.latest) - c) / a)
        return float(10.0 ** (sum(logs) / len(logs)))

    def ranges(self) -> dict[LinkKey, float]:
        """One distance per unordered pair (``pair_range``)."""
        pairs = dict.fromkeys(self.pair(*key) for key in self._stats)
        return {pair: self.pair_range(*pair) for pair in pairs}


def report_values(samples: Sequence[SampleLike], unit: str) -> list[tuple[int, int, float]]:
    """One report's samples as (tx, rx, value in ``unit``): ``Measurements.from_samples``'s checks and
    conversion (a sensor measuring itself, non-finite RSSI, ADC without battery: MeasurementError;
    exact repeats by ``repeat_key`` dropped) without building arrays for a handful of samples."""
    return [(tx, rx, value) for tx, rx, value, _ in report_samples(samples, Calibration(unit=unit))]  # type: ignore[arg-type]


def report_samples(
    samples: Sequence[SampleLike], calibration: Calibration
) -> list[tuple[int, int, float, int]]:
    """``report_values`` with each sample's channel label (0: none recorded), and the reading moved
    by its channel's calibration offset as ``Measurements.from_samples`` moves it."""
    unit = calibration.unit
    shift = channel_offsets(calibration)
    out: list[tuple[int, int, float, int]] = []
    seen: set[RepeatKey] = set()
    for k, sample in enumerate(samples):
        tx, rx = int(sample.tx), int(sample.rx)
        if tx == rx:
            raise MeasurementError(f"sample {k + 1} ({tx}->{rx}): a sensor cannot measure itself")
        key = repeat_key(sample)
        if key is not None:
            if key in seen:
                continue
            seen.add(key)
        label = int(getattr(sample, "channel", None) or 0)
        # ``_to_unit``'s common case inline (a finite reading already in the unit); anything else,
        # errors included, through it (the message's place only built then).
        value = float(sample.rssi)
        kind = sample.kind
        if not (math.isfinite(value) and (kind == unit or (not kind and unit == "dbm"))):
            value = _to_unit(sample, unit, f"sample {k + 1} ({tx}->{rx})")
        out.append((tx, rx, value - shift.get(label, 0.0), label))
    return out


def core_group(candidates: Iterable[int], neighbours: Callable[[int], set[int]], min_links: int) -> list[int]:
    """The first group that can be laid out: the triangle of lowest ids, grown by sensors with
    ``min_links`` links into the group; empty when there is no triangle yet."""
    cand = sorted(set(candidates))
    allowed = set(cand)
    adj = {i: neighbours(i) & allowed for i in cand}
    triangle: list[int] = []
    for i in cand:
        for j in sorted(p for p in adj[i] if p > i):
            common = sorted(k for k in adj[i] & adj[j] if k > j)
            if common:
                triangle = [i, j, common[0]]
                break
        if triangle:
            break
    if not triangle:
        return []
    group = set(triangle)
    grown = True
    while grown:
        grown = False
        for node in cand:
            if node not in group and len(adj[node] & group) >= min_links:
                group.add(node)
                grown = True
    return sorted(group)


def flatness(points: FloatArray) -> float:
    """Smallest over largest singular value of the centred points: 0 when they are collinear."""
    if points.shape[0] < 3:
        return 0.0
    sv = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return float(sv[-1] / sv[0]) if sv[0] > 0.0 else 0.0


def multilaterate(points: FloatArray, d: FloatArray) -> FloatArray:
    """Least-squares position from ranges to known points; their centroid when they are collinear."""
    centroid = points.mean(axis=0)
    if points.shape[0] < 3:
        return np.asarray(centroid, dtype=np.float64)
    A = 2.0 * (points[1:] - points[0])
    b = d[0] ** 2 - d[1:] ** 2 + (points[1:] ** 2).sum(axis=1) - (points[0] ** 2).sum()
    sol, _res, rank, _sv = np.linalg.lstsq(A, b, rcond=None)
    if rank < 2 or not np.all(np.isfinite(sol)):
        return np.asarray(centroid, dtype=np.float64)
    return np.asarray(sol, dtype=np.float64)
