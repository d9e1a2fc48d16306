"""Measurements and the RSS-domain measurement model.

``Measurements`` holds raw RSSI samples as numpy arrays (one entry per sample); ``Links`` holds
them aggregated per link (mean in dB, count, spread within the link). The measurement model is the
paper's eq. 1 generalized with per-node offsets (docs/estimation.md)::

    s_l = c_l + t_i + r_j + a_l * log10(d_ij)        l = (i -> j): i transmitted, j measured

where ``a_l`` and ``c_l`` come from the calibration (per receiving sensor when the calibration has
a per-sensor entry, ``c_l`` absorbing ``a log10 b`` and the transmitter's ``tx_offset_db``), and
``t_i``, ``r_j`` are unknown transmit / receive offsets. A *symmetric* link (both directions
averaged or pooled into one) sees ``(t_i + r_j + t_j + r_i) / 2``.

State vector order everywhere in the estimator: ``[x_1, y_1, x_2, y_2, ...]`` (node index order,
not id order), then, when offsets are estimated, ``[t_1 .. t_n, r_1 .. r_n]``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp

from snapd.domain import SampleKey, sample_key
from snapd.errors import UsageError
from snapd.estimator.arrays import unique_ints
from snapd.estimator.calibration import Calibration, adc_to_dbm, dbm_to_adc

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]

LN10 = math.log(10.0)
# Distances below this are clipped in log10(d): two sensors are never closer than their antennas,
# and the clip keeps the model finite when an iterate puts two nodes on top of each other.
MIN_DISTANCE_M = 0.05
# Share of a link's static shadowing variance common to every radio channel; the rest changes
# from channel to channel (frequency-selective multipath). Measured on an all-pairs recording on
# 8 channels at 2.4 GHz: 6.1 dB shared, 4.7 dB per (link, channel). A calibration's sigma_db is
# the single-channel spread; a link measured on K channels keeps shared + (1 - shared) / K of it.
CHANNEL_SHARED = 6.1**2 / (6.1**2 + 4.7**2)


class MeasurementError(UsageError):
    """Measurements the estimator cannot use (non-finite RSSI, unknown ids, no data, ...)."""


class SampleLike(Protocol):
    """Anything with the fields of one RSSI sample (``snapd.domain.Sample`` is one)."""

    @property
    def tx(self) -> int: ...
    @property
    def rx(self) -> int: ...
    @property
    def rssi(self) -> float: ...
    @property
    def kind(self) -> str: ...
    @property
    def battery_mv(self) -> int | None: ...


def _to_unit(sample: SampleLike, unit: str, where: str) -> float:
    kind = (sample.kind or "dbm").lower()
    value = float(sample.rssi)
    if not math.isfinite(value):
        raise MeasurementError(f"{where}: RSSI {sample.rssi!r} is not a finite number")
    if kind == unit:
        return value
    if kind not in ("dbm", "adc"):
        raise MeasurementError(f"{where}: RSSI kind {sample.kind!r} is not dbm or adc")
    battery = sample.battery_mv
    if battery is None or not battery > 0:
        raise MeasurementError(
            f"{where}: a {kind} reading needs the measuring sensor's battery_mv to become {unit}"
        )
    return adc_to_dbm(value, battery) if unit == "dbm" else dbm_to_adc(value, battery)


def _where(k: int, sample: SampleLike) -> str:
    """How an error names the k-th sample (from 0)."""
    return f"sample {k + 1} ({sample.tx}->{sample.rx})"


RepeatKey = SampleKey


def channel_offsets(calibration: Calibration | None) -> dict[int, float]:
    """What to subtract from a reading on each channel with a ``[calibration.channels.N]`` entry:
    ``c_N - c`` (``Calibration.channel_offset``); a channel without one keeps its readings."""
    if calibration is None:
        return {}
    return {label: calibration.channel_offset(label) for label in calibration.channels}


def repeat_key(sample: SampleLike) -> RepeatKey | None:
    """What makes two samples one delivered twice: snapd's one rule, ``snapd.domain.sample_key``."""
    return sample_key(sample)  # type: ignore[arg-type]  # SampleLike has Sample's fields


@dataclass(frozen=True, slots=True)
class Measurements:
    """Raw RSSI samples as arrays.

    Attributes
    ----------
    node_ids : (n,) int64, sorted unique sensor ids (every sensor with a sample, plus declared ones)
    tx, rx : (k,) intp, index into ``node_ids`` of the transmitter and of the measuring sensor
    rssi : (k,) float64, in ``unit``
    unit : "dbm" or "adc", the unit of ``rssi`` (the calibration's unit)
    duplicates : number of samples dropped as exact repeats (same tx, rx, round, seq and t)
    channel : (k,) int64 radio channel label of each sample (0: not recorded), or None
    """

    node_ids: npt.NDArray[np.int64]
    tx: IntArray
    rx: IntArray
    rssi: FloatArray
    unit: str = "dbm"
    duplicates: int = 0
    channel: npt.NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        k = self.rssi.shape[0]
        if self.tx.shape != (k,) or self.rx.shape != (k,):
            raise MeasurementError("tx, rx and rssi must be 1-D arrays of the same length")
        if not np.all(np.isfinite(self.rssi)):
            bad = int(np.flatnonzero(~np.isfinite(self.rssi))[0])
            raise MeasurementError(f"sample {bad}: RSSI {self.rssi[bad]!r} is not a finite number")
        n = self.node_ids.shape[0]
        if k and (self.tx.min() < 0 or self.rx.min() < 0 or self.tx.max() >= n or self.rx.max() >= n):
            raise MeasurementError("tx/rx index outside node_ids")
        if np.any(self.tx == self.rx):
            bad = int(np.flatnonzero(self.tx == self.rx)[0])
            raise MeasurementError(
                f"sample {bad}: sensor {self.node_ids[self.tx[bad]]} cannot measure itself"
            )
        if unique_ints(self.node_ids).shape[0] != n:
            raise MeasurementError("node_ids must be unique")
        if self.channel is not None and self.channel.shape != (k,):
            raise MeasurementError("channel must be a 1-D array as long as rssi")

    @property
    def n_nodes(self) -> int:
        return int(self.node_ids.shape[0])

    def index_of(self, node_id: int) -> int:
        """Index of a sensor id; MeasurementError naming it when unknown."""
        k = int(np.searchsorted(self.node_ids, node_id))
        if k >= self.n_nodes or int(self.node_ids[k]) != node_id:
            raise MeasurementError(f"sensor {node_id} is unknown (no measurements involve it)")
        return k

    @classmethod
    def from_arrays(
        cls,
        tx_ids: Sequence[int] | npt.ArrayLike,
        rx_ids: Sequence[int] | npt.ArrayLike,
        rssi: Sequence[float] | npt.ArrayLike,
        *,
        unit: str = "dbm",
        nodes: Iterable[int] = (),
    ) -> Measurements:
        """From sensor ids and RSSI values already in ``unit``; ``nodes`` declares sensors without data."""
        tx_a = np.asarray(tx_ids, dtype=np.int64).reshape(-1)
        rx_a = np.asarray(rx_ids, dtype=np.int64).reshape(-1)
        s = np.asarray(rssi, dtype=np.float64).reshape(-1)
        if not (tx_a.shape == rx_a.shape == s.shape):
            raise MeasurementError("tx, rx and rssi must have the same length")
        ids = unique_ints(np.concatenate([tx_a, rx_a, np.asarray(list(nodes), dtype=np.int64)]))
        return cls(
            node_ids=ids,
            tx=np.searchsorted(ids, tx_a).astype(np.intp),
            rx=np.searchsorted(ids, rx_a).astype(np.intp),
            rssi=s,
            unit=unit,
        )

    @classmethod
    def from_samples(
        cls,
        samples: Iterable[SampleLike],
        calibration: Calibration | None = None,
        *,
        nodes: Iterable[int] = (),
    ) -> Measurements:
        """From sample objects (``snapd.domain.Sample`` or any ``SampleLike``).

        Readings are converted to the calibration's unit (ADC <-> dBm with the measuring sensor's
        battery voltage), and a reading on a channel with a per-channel entry in the calibration is
        moved by that channel's offset (``channel_offsets``) onto the calibration's one model. Exact repeats (same tx, rx, ``round``, ``seq`` and ``t``, when the sample
        has a ``seq``) are dropped and counted in ``duplicates``: a sample delivered twice is one
        sample (``repeat_key``).
        """
        unit = calibration.unit if calibration is not None else "dbm"
        offsets = channel_offsets(calibration)
        tx: list[int] = []
        rx: list[int] = []
        values: list[float] = []
        channels: list[int] = []
        seen: set[RepeatKey] = set()
        duplicates = 0
        for k, sample in enumerate(samples):
            if sample.tx == sample.rx:
                raise MeasurementError(f"{_where(k, sample)}: a sensor cannot measure itself")
            key = repeat_key(sample)
            if key is not None:
                if key in seen:
                    duplicates += 1
                    continue
                seen.add(key)
            label = int(getattr(sample, "channel", None) or 0)
            # The common case, a finite reading already in the unit, without building the error
            # text of ``_to_unit`` for each of a large file's samples (285,000 at 10,000 sensors);
            # anything else goes through it for its checks, conversion and messages.
            value = float(sample.rssi)
            if not ((sample.kind or "dbm").lower() == unit and math.isfinite(value)):
                value = _to_unit(sample, unit, _where(k, sample))
            values.append(value - offsets.get(label, 0.0))
            tx.append(int(sample.tx))
            rx.append(int(sample.rx))
            channels.append(label)
        m = cls.from_arrays(tx, rx, values, unit=unit, nodes=nodes)
        labels = np.asarray(channels, dtype=np.int64)
        # One channel (or none recorded) is the single-channel case: no channel array at all.
        several = np.unique(labels[labels > 0]).shape[0] > 1
        return cls(m.node_ids, m.tx, m.rx, m.rssi, unit, duplicates, labels if several else None)


@dataclass(frozen=True, slots=True)
class Links:
    """Samples aggregated per link.

    Attributes
    ----------
    n_nodes : number of nodes the indices refer to
    tx, rx : (m,) intp, node indices (for a symmetric link, tx < rx and the order carries no meaning)
    mean : (m,) float64, mean RSSI of the link's samples (in dB: averaging in dB, not in metres)
    count : (m,) int64, number of samples behind ``mean``
    spread : (m,) float64, sample variance within the link (0 when count == 1); with channels,
        within each (link, channel), pooled
    symmetric : (m,) bool, True when both directions were combined into this link
    channels : (m,) int64, on how many radio channels the link was measured (all 1 without them)
    """

    n_nodes: int
    tx: IntArray
    rx: IntArray
    mean: FloatArray
    count: npt.NDArray[np.int64]
    spread: FloatArray
    symmetric: npt.NDArray[np.bool_]
    channels: npt.NDArray[np.int64] | None = None

    def channel_count(self) -> npt.NDArray[np.int64]:
        """On how many channels each link was measured (1 without channel data)."""
        if self.channels is None:
            return np.ones(self.size, dtype=np.int64)
        return self.channels

    @property
    def size(self) -> int:
        return int(self.mean.shape[0])

    def degree(self) -> npt.NDArray[np.int64]:
        """Number of distinct neighbours of each node."""
        a = np.minimum(self.tx, self.rx)
        b = np.maximum(self.tx, self.rx)
        pairs = unique_ints(a * self.n_nodes + b)
        deg = np.zeros(self.n_nodes, dtype=np.int64)
        np.add.at(deg, pairs // self.n_nodes, 1)
        np.add.at(deg, pairs % self.n_nodes, 1)
        return deg

    def pooled_fast_variance(self) -> float:
        """Within-link (fast fading) variance pooled over links with repeated samples; 0 if none."""
        dof = self.count - 1
        total = int(dof.sum())
        if total <= 0:
            return 0.0
        return float((self.spread * dof).sum() / total)


def group_links(
    n_nodes: int,
    tx: IntArray,
    rx: IntArray,
    rssi: FloatArray,
    *,
    symmetric: bool = False,
    channel: npt.NDArray[np.int64] | None = None,
) -> Links:
    """Aggregate samples per link; with ``symmetric`` the two directions of a pair form one link.

    With ``channel`` (each sample's channel label), a link's samples are first reduced per
    channel (their mean in dB) and the link's mean is the power (mW) average of its channels'
    means, in dB: each channel weighs the same however many of its polls came back. The power
    average, not the dB one: a calibration without per-channel entries describes each link's
    power-averaged mean over its channels, and measured on lab-2g4's radio (8 channels, one poll
    each, 40 networks) it locates slightly better: 2.08 m against 2.17 m for the dB mean (paired
    difference 0.09 +- 0.07 m; one channel: 2.79 m). docs/estimation.md, "Channels".
    """
    if symmetric:
        a, b = np.minimum(tx, rx), np.maximum(tx, rx)
    else:
        a, b = tx, rx
    key = a.astype(np.int64) * n_nodes + b
    if channel is not None:
        return _group_channels(n_nodes, key, rssi, channel, symmetric)
    uniq, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=rssi, minlength=uniq.shape[0])
    mean = sums / counts
    dev = rssi - mean[inverse]
    ss = np.bincount(inverse, weights=dev * dev, minlength=uniq.shape[0])
    spread = np.where(counts > 1, ss / np.maximum(counts - 1, 1), 0.0)
    return Links(
        n_nodes=n_nodes,
        tx=(uniq // n_nodes).astype(np.intp),
        rx=(uniq % n_nodes).astype(np.intp),
        mean=mean.astype(np.float64),
        count=counts.astype(np.int64),
        spread=spread.astype(np.float64),
        symmetric=np.full(uniq.shape[0], symmetric, dtype=np.bool_),
    )


def _group_channels(
    n_nodes: int,
    key: npt.NDArray[np.int64],
    rssi: FloatArray,
    channel: npt.NDArray[np.int64],
    symmetric: bool,
) -> Links:
    sub = np.unique(np.stack([key, channel.astype(np.int64)], axis=1), axis=0, return_inverse=True)
    pairs, inv = sub[0], np.asarray(sub[1]).reshape(-1)
    counts_c = np.bincount(inv, minlength=pairs.shape[0])
    mean_c = np.bincount(inv, weights=rssi, minlength=pairs.shape[0]) / counts_c
    dev = rssi - mean_c[inv]
    ss_c = np.bincount(inv, weights=dev * dev, minlength=pairs.shape[0])
    uniq, link_of, k = np.unique(pairs[:, 0], return_inverse=True, return_counts=True)
    # The power (mW) mean of the channels' means, in dB, each channel weighing the same.
    top = np.maximum.reduceat(mean_c, np.r_[0, np.cumsum(k)[:-1]])  # pairs are sorted by link
    power = np.bincount(link_of, weights=10.0 ** ((mean_c - top[link_of]) / 10.0)) / k
    mean = top + 10.0 * np.log10(power)
    count = np.bincount(link_of, weights=counts_c).astype(np.int64)
    ss = np.bincount(link_of, weights=ss_c)
    dof = np.bincount(link_of, weights=counts_c - 1)
    spread = np.where(dof > 0, ss / np.maximum(dof, 1), 0.0)
    return Links(
        n_nodes=n_nodes,
        tx=(uniq // n_nodes).astype(np.intp),
        rx=(uniq % n_nodes).astype(np.intp),
        mean=mean.astype(np.float64),
        count=count,
        spread=spread.astype(np.float64),
        symmetric=np.full(uniq.shape[0], symmetric, dtype=np.bool_),
        channels=k.astype(np.int64),
    )


@dataclass(frozen=True, slots=True)
class Channel:
    """Per-link channel parameters of eq. 1 (``b`` folded into ``c``): ``s = c + a log10 d``."""

    a: FloatArray
    c: FloatArray


def link_channel(links: Links, calibration: Calibration, node_ids: npt.NDArray[np.int64]) -> Channel:
    """``a`` and ``c`` for every link from the calibration (per-sensor entries for the receiver).

    Per the calibration TOML (docs/formats.md) a sensor's ``a, b, c`` describe readings measured BY it and its
    ``tx_offset_db`` its transmitter. For a symmetric link both ends' values are averaged.
    """
    if calibration.a == 0.0:
        raise MeasurementError("calibration a = 0 means RSSI does not depend on distance")
    n = node_ids.shape[0]
    a_rx = np.full(n, calibration.a)
    c_rx = np.full(n, calibration.c + calibration.a * math.log10(calibration.b))
    t_off = np.zeros(n)
    for node_id, nc in calibration.nodes.items():
        k = int(np.searchsorted(node_ids, node_id))
        if k >= n or int(node_ids[k]) != node_id:
            continue  # a calibrated sensor that took no part in these measurements
        a = nc.a if nc.a is not None else calibration.a
        b = nc.b if nc.b is not None else calibration.b
        c = nc.c if nc.c is not None else calibration.c
        if a == 0.0:
            raise MeasurementError(f"calibration of sensor {node_id}: a = 0")
        a_rx[k] = a
        c_rx[k] = c + a * math.log10(b)
        t_off[k] = nc.tx_offset_db
    a_l = a_rx[links.rx]
    c_l = c_rx[links.rx] + t_off[links.tx]
    sym = links.symmetric
    if np.any(sym):
        a_l = np.where(sym, 0.5 * (a_rx[links.rx] + a_rx[links.tx]), a_l)
        c_l = np.where(sym, 0.5 * (c_rx[links.rx] + c_rx[links.tx] + t_off[links.tx] + t_off[links.rx]), c_l)
    return Channel(a=a_l.astype(np.float64), c=c_l.astype(np.float64))


def distances(positions: FloatArray, tx: IntArray, rx: IntArray) -> FloatArray:
    """Euclidean distance of every link, (m,)."""
    diff = positions[tx] - positions[rx]
    return np.asarray(np.hypot(diff[:, 0], diff[:, 1]), dtype=np.float64)


def offset_term(links: Links, tx_offset: FloatArray | None, rx_offset: FloatArray | None) -> FloatArray:
    """``t_i + r_j`` per link (the half-sum of both directions for symmetric links)."""
    m = links.size
    out = np.zeros(m)
    if tx_offset is None or rx_offset is None:
        return out
    direct = tx_offset[links.tx] + rx_offset[links.rx]
    both = 0.5 * (direct + tx_offset[links.rx] + rx_offset[links.tx])
    return np.asarray(np.where(links.symmetric, both, direct), dtype=np.float64)


@dataclass(frozen=True, slots=True)
class RssLinks:
    """Eq. 1 evaluated for m links at one state, with its Jacobian (GTSAM's ``evaluateError``).

    ``predicted`` is ``h_l = c_l + o_l + a_l log10 max(d_l, MIN_DISTANCE_M)``; ``d_tx`` (m, 2) is
    ``dh_l / dp_tx``, so ``dh_l / dp_rx = -d_tx`` and ``dh_l / do_l = 1``: ``a_l / ln10 * (p_tx - p_rx)
    / d_l**2``, zero where ``d`` is clipped. ``residual(z)`` is ``z - h``.
    """

    predicted: FloatArray
    d_tx: FloatArray

    def residual(self, z: FloatArray) -> FloatArray:
        return np.asarray(z - self.predicted, dtype=np.float64)


def rss_links(
    p_tx: FloatArray, p_rx: FloatArray, a: FloatArray, c: FloatArray, offset: FloatArray | None = None
) -> RssLinks:
    """Eq. 1 and its gradient for links from ``p_tx`` (m, 2) to ``p_rx`` (m, 2) with channel
    ``a``, ``c`` (m,) and, when given, the offsets' sum ``o`` (m,) on each link.

    The one RSS model: the batch solve, the paper's Gauss-Newton, the recursive update and its
    relinearization all evaluate their residuals and Jacobians here (the recursive update through
    ``rss_terms``, its arithmetic with the per-link constants worked out once per report).
    """
    h, d_tx = rss_terms(p_tx - p_rx, 0.5 * a, a / LN10, c)
    if offset is not None:
        h = h + offset
    return RssLinks(np.asarray(h, dtype=np.float64), np.asarray(d_tx, dtype=np.float64))


def rss_terms(
    diff: FloatArray, half_a: FloatArray, a_ln10: FloatArray, c: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``rss_links`` without offsets from ``diff = p_tx - p_rx`` (m, 2) and the constants ``0.5 a``
    and ``a / ln 10``: ``(h, d_tx)``, the same operations in the same order (the same bits), for a
    caller that evaluates the same few links many times (the recursive update, about four times per
    report, where each numpy call costs more than its arithmetic)."""
    # ``(diff * diff).sum(1)`` and ``maximum`` give the bits of ``einsum("ij,ij->i")`` and
    # ``where(clipped, MIN², d2)`` in fewer microseconds (a handful of links: the call is the cost).
    sq = diff * diff
    d2 = np.add.reduce(sq, axis=1)  # ``sq.sum(1)`` without its Python wrapper (the same reduction)
    clipped = d2 < MIN_DISTANCE_M**2
    d2c = np.maximum(d2, MIN_DISTANCE_M**2)
    # log10 d = log10(d²) / 2: no square root per link.
    h: FloatArray = c + half_a * np.log10(d2c)
    d_tx: FloatArray = diff * np.where(clipped, 0.0, a_ln10 / d2c)[:, None]
    return h, d_tx


def link_model(
    positions: FloatArray,
    links: Links,
    channel: Channel,
    tx_offset: FloatArray | None = None,
    rx_offset: FloatArray | None = None,
) -> RssLinks:
    """``rss_links`` for every link of ``links`` at ``positions`` (n, 2) and per-node offsets."""
    offset = None if tx_offset is None or rx_offset is None else offset_term(links, tx_offset, rx_offset)
    return rss_links(positions[links.tx], positions[links.rx], channel.a, channel.c, offset)


def predict_rssi(
    positions: FloatArray,
    links: Links,
    channel: Channel,
    tx_offset: FloatArray | None = None,
    rx_offset: FloatArray | None = None,
) -> FloatArray:
    """Predicted RSSI of every link, (m,): ``c_l + t_i + r_j + a_l log10 max(d_ij, MIN_DISTANCE_M)``."""
    return link_model(positions, links, channel, tx_offset, rx_offset).predicted


def rssi_jacobian(
    positions: FloatArray, links: Links, channel: Channel, *, with_offsets: bool = False
) -> sp.csr_matrix:
    """Jacobian of ``predict_rssi`` w.r.t. the state, sparse (m, 2n) or (m, 4n) with offsets."""
    return state_jacobian(link_model(positions, links, channel).d_tx, links, with_offsets=with_offsets)


def state_jacobian(d_tx: FloatArray, links: Links, *, with_offsets: bool = False) -> sp.csr_matrix:
    """``RssLinks.d_tx`` laid out over the state, sparse (m, 2n) or (m, 4n) with offsets.

    Position part: ``d_tx`` on ``p_i`` and its negative on ``p_j``, four non-zeros per row. Offset
    part: 1 on ``t_i`` and ``r_j`` (0.5 on each of the four offsets of a symmetric link).
    """
    n = links.n_nodes
    m = links.size
    g = d_tx
    rows = np.repeat(np.arange(m), 4)
    ti, rj = links.tx, links.rx
    cols = np.stack([2 * ti, 2 * ti + 1, 2 * rj, 2 * rj + 1], axis=1).reshape(-1)
    vals = np.stack([g[:, 0], g[:, 1], -g[:, 0], -g[:, 1]], axis=1).reshape(-1)
    width = 2 * n
    if with_offsets:
        width = 4 * n
        sym = links.symmetric
        direct_rows = np.flatnonzero(~sym)
        sym_rows = np.flatnonzero(sym)
        o_rows = [np.repeat(direct_rows, 2), np.repeat(sym_rows, 4)]
        o_cols = [
            np.stack([2 * n + ti[direct_rows], 3 * n + rj[direct_rows]], axis=1).reshape(-1),
            np.stack(
                [
                    2 * n + ti[sym_rows],
                    3 * n + rj[sym_rows],
                    2 * n + rj[sym_rows],
                    3 * n + ti[sym_rows],
                ],
                axis=1,
            ).reshape(-1),
        ]
        o_vals = [np.ones(2 * direct_rows.shape[0]), np.full(4 * sym_rows.shape[0], 0.5)]
        rows = np.concatenate([rows, *o_rows])
        cols = np.concatenate([cols, *o_cols])
        vals = np.concatenate([vals, *o_vals])
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, width))
