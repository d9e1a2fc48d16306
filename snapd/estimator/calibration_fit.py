"""Fitting the paper's calibration (eq. 1) from RSSI samples at known positions.

Eq. 1, ``s = a log10(b d) + c``, has two identifiable parameters, not three: ``a log10(b d) + c =
a log10 d + (a log10 b + c)``. So ``b = 1`` and ``a`` (= -10 n_p in dBm) and ``c`` (the RSSI at
1 m) are fitted; the result is reported in the paper's form with ``b = 1``.

The fit works on per-link means in dB (docs/estimation.md: shadowing is static per link, so
fifty samples of one link are one observation of its shadowing, not fifty), with a Huber loss so
that a few reflected or blocked links do not tilt the line. ``sigma_db`` is the spread of the link
means around the fitted line: the static shadowing the estimator must weigh links by.

Samples on several radio channels (``fit_channels``): each link's mean is the power average of
its channels' means, as the estimator takes it; each channel's offset is fitted from the links
themselves (a link effect plus a channel effect, no geometry) and written as the channel's ``c``;
the line is fitted to the links' means with those offsets taken out; and ``sigma_db`` is the
single-channel spread that, lowered with each link's K as the estimator lowers it, gives the
spread the fit found (docs/estimation.md, "Channels").

Lives beside ``calibration.py`` rather than inside it because it builds on ``model.py``'s sample
containers, and ``model.py`` itself imports ``calibration.py``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from snapd.errors import UsageError
from snapd.estimator.calibration import Calibration, ChannelCalibration, NodeCalibration, Unit
from snapd.estimator.model import (
    CHANNEL_SHARED,
    FloatArray,
    Links,
    Measurements,
    SampleLike,
    distances,
    group_links,
)
from snapd.estimator.robust import HUBER_K, huber_weights

# A fitted sigma below this is a noise-free (simulated or quantized) data set; the estimator
# weighs links by 1/sigma^2, so a zero would make every link infinitely certain.
SIGMA_FLOOR_DB = 0.1
OUTLIER_SIGMAS = 3.0
# Two links whose log10-distances differ by less than this carry no information on the slope.
MIN_LOG_SPREAD = 0.02
# A channel's offset is fitted from at least this many links measured on it and on another channel.
MIN_LINKS_PER_CHANNEL = 3


class CalibrationError(UsageError):
    """Data from which no calibration can be fitted (too few links, one distance, no slope, ...)."""


@dataclass(frozen=True, slots=True)
class PathLossFit:
    """One line ``s = a log10 d + c`` fitted to link means.

    Attributes
    ----------
    a, c : the fitted slope (unit per decade of distance) and the value at 1 m
    a_stderr, c_stderr : their standard errors
    sigma_db : spread of the link means around the line (dof-corrected RMS), in the unit
    rmse_db : plain root-mean-square residual
    r_squared : share of the variance of the link means explained by distance
    residuals : (m,) link mean minus fitted line
    weights : (m,) final Huber weights (1 = inlier)
    """

    a: float
    c: float
    a_stderr: float
    c_stderr: float
    sigma_db: float
    rmse_db: float
    r_squared: float
    residuals: FloatArray
    weights: FloatArray

    @property
    def path_loss_exponent(self) -> float:
        return -self.a / 10.0


@dataclass(frozen=True, slots=True)
class SensorFit:
    """Per-sensor result: the receive function (``a``, ``c``) and the transmitter's offset."""

    node_id: int
    a: float | None  # None: too few links measured by this sensor to fit its own slope
    c: float | None  # None: this sensor measured nothing
    tx_offset_db: float
    links_measured: int
    links_sent: int


@dataclass(frozen=True, slots=True)
class ChannelFit:
    """The per-channel part of a fit on samples of several radio channels.

    ``offset_db`` by channel label: how far that channel reads above the links' mean over their
    channels (the gauge: the offsets average to 0 over the channels); ``sigma_links_db`` the
    spread of the links' channel-combined means around the line; ``mean_channels`` how many
    channels a link was measured on, on average; ``skipped`` channels without an offset (too few
    links measured on them and another channel: their readings are taken as they are).
    """

    offset_db: dict[int, float]
    sigma_links_db: float
    mean_channels: float
    skipped: tuple[int, ...] = ()

    def summary(self) -> str:
        shown = ", ".join(f"{k}: {v:+.2f}" for k, v in sorted(self.offset_db.items()))
        line = (
            f"{len(self.offset_db)} channel(s) (a link on {self.mean_channels:.1f} on average), offsets "
            f"{shown}; links' channel-combined means spread {self.sigma_links_db:.3f}, so sigma_db is "
            "the single-channel spread"
        )
        if self.skipped:
            line += f"; channel(s) {', '.join(map(str, self.skipped))}: too few links, no offset"
        return line


@dataclass(frozen=True, slots=True)
class CalibrationFit:
    """A fitted calibration and how well it fits.

    ``calibration`` is ready to write (per-sensor entries only with ``per_sensor``); ``network`` is
    the single-line fit over all links; ``outliers`` are directed links (tx, rx) whose mean lies more
    than three sigma off the line; ``sigma_fast_db`` is the pooled spread within links (fast fading,
    0 when every link has one sample).
    """

    calibration: Calibration
    network: PathLossFit
    unit: Unit
    samples: int
    links: int
    distance_range_m: tuple[float, float]
    sigma_fast_db: float
    outliers: tuple[tuple[int, int], ...]
    sensors: dict[int, SensorFit] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    channels: ChannelFit | None = None

    def summary(self) -> str:
        """Several lines for a person: the fit in the paper's form, its quality, its warnings."""
        cal, net = self.calibration, self.network
        if self.unit == "dbm":
            slope = (
                f"path-loss exponent n_p = {net.path_loss_exponent:.3f} +- {net.a_stderr / 10:.3f}, "
                f"RSSI at 1 m = {cal.c:.2f} +- {net.c_stderr:.2f}"
            )
            spread = f"; sigma/n_p = {cal.sigma_db / abs(net.path_loss_exponent):.2f}"
        else:
            # In raw CC1000 counts a is no path-loss exponent (a higher reading is a weaker
            # signal, and the scale depends on the battery): say what the numbers are instead.
            slope = (
                f"slope a = {net.a:.3f} +- {net.a_stderr:.3f} ADC counts per decade of distance, "
                f"reading at 1 m = {cal.c:.2f} +- {net.c_stderr:.2f} (fit with --unit dbm for n_p)"
            )
            spread = ""
        lines = [
            f"eq. 1: s = {cal.a:.3f} * log10({cal.b:g} * d) + {cal.c:.3f}  ({self.unit}, d in m)",
            slope,
            f"sigma_db = {cal.sigma_db:.3f} (static, per link, in {self.unit}), "
            f"fast fading {self.sigma_fast_db:.3f}{spread}",
            f"{self.links} links from {self.samples} samples, d = {self.distance_range_m[0]:.2f} .. "
            f"{self.distance_range_m[1]:.2f} m, R^2 = {net.r_squared:.3f}, rmse {net.rmse_db:.3f}",
        ]
        if self.channels is not None:
            lines.append(self.channels.summary())
        if self.outliers:
            shown = ", ".join(f"{t}->{r}" for t, r in self.outliers[:10])
            more = f" and {len(self.outliers) - 10} more" if len(self.outliers) > 10 else ""
            lines.append(
                f"{len(self.outliers)} outlier link(s) beyond {OUTLIER_SIGMAS:g} sigma: {shown}{more}"
            )
        lines += list(self.notes)
        return "\n".join(lines)


def _irls(
    X: FloatArray, y: FloatArray, *, robust: bool, huber_k: float = HUBER_K
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Huber-IRLS for ``y = X beta``: (beta, weights, covariance of beta, sigma).

    The scale is the MAD of the residuals, re-estimated each iteration. Raises CalibrationError when
    X is rank-deficient (a parameter the data cannot determine).
    """
    m, p = X.shape
    if np.linalg.matrix_rank(X) < p:
        raise CalibrationError("the links do not determine every parameter (rank-deficient design)")
    w = np.ones(m)
    beta = np.linalg.lstsq(X, y, rcond=None)[0]
    if robust:
        for _ in range(100):
            r = y - X @ beta
            scale = 1.4826 * float(np.median(np.abs(r - np.median(r))))
            if scale <= 1e-12:
                break
            u = r / scale
            w = huber_weights(u, huber_k)
            sw = np.sqrt(w)
            new = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)[0]
            done = bool(np.max(np.abs(new - beta)) < 1e-10)
            beta = new
            if done:
                break
    r = y - X @ beta
    # sigma is the plain dof-corrected spread around the robust line, tails included: the estimator
    # takes it as the shadowing's standard deviation, and a Huber-weighted spread would understate it
    # and make its covariances overconfident (docs/benchmarks.md).
    sigma = math.sqrt(float((r * r).sum()) / max(m - p, 1))
    cov = np.asarray(sigma**2 * np.linalg.inv((X * w[:, None]).T @ X), dtype=np.float64)
    return np.asarray(beta, dtype=np.float64), w, cov, sigma


def fit_path_loss(
    distance_m: npt.ArrayLike, rssi: npt.ArrayLike, *, unit: Unit = "dbm", robust: bool = True
) -> PathLossFit:
    """Fit ``s = a log10 d + c`` (eq. 1 with b = 1) to one value per link.

    Parameters
    ----------
    distance_m : (m,) true distances in metres, all > 0
    rssi : (m,) the links' mean RSSI in ``unit``
    unit : "dbm" (RSSI falls with distance: a < 0) or "adc" (CC1000 ADC rises with distance: a > 0)
    robust : Huber loss (k = 1.345 on MAD-scaled residuals) instead of plain least squares

    Raises
    ------
    CalibrationError : fewer than 3 links, non-positive or non-finite values, one distance only,
        or a fitted slope of the wrong sign or not distinguishable from 0
    """
    d = np.asarray(distance_m, dtype=np.float64).reshape(-1)
    s = np.asarray(rssi, dtype=np.float64).reshape(-1)
    if d.shape != s.shape:
        raise CalibrationError(f"{d.shape[0]} distances but {s.shape[0]} RSSI values")
    if d.shape[0] < 3:
        raise CalibrationError(
            f"{d.shape[0]} link(s): at least 3 links at known distances are needed to fit a, c and sigma"
        )
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(s))):
        raise CalibrationError("a distance or RSSI value is not a finite number")
    if np.any(d <= 0.0):
        raise CalibrationError("a distance is zero or negative: two sensors at the same position")
    logd = np.log10(d)
    if float(logd.max() - logd.min()) < MIN_LOG_SPREAD:
        raise CalibrationError(
            f"every link is about {float(np.median(d)):.3g} m long: the slope a cannot be separated "
            "from c without links at different distances"
        )
    X = np.column_stack([logd, np.ones_like(logd)])
    beta, w, cov, sigma = _irls(X, s, robust=robust)
    a, c = float(beta[0]), float(beta[1])
    a_se, c_se = math.sqrt(max(float(cov[0, 0]), 0.0)), math.sqrt(max(float(cov[1, 1]), 0.0))
    _check_slope(a, a_se, unit)
    r = s - X @ beta
    ss_tot = float(((s - s.mean()) ** 2).sum())
    return PathLossFit(
        a=a,
        c=c,
        a_stderr=a_se,
        c_stderr=c_se,
        sigma_db=sigma,
        rmse_db=math.sqrt(float((r * r).mean())),
        r_squared=1.0 - float((r * r).sum()) / ss_tot if ss_tot > 0 else 0.0,
        residuals=r,
        weights=w,
    )


def _check_slope(a: float, a_se: float, unit: Unit, who: str = "") -> None:
    expected = "falls" if unit == "dbm" else "rises"
    if a == 0.0 or (a_se > 0 and abs(a) < 2.0 * a_se):
        raise CalibrationError(
            f"{who}fitted a = {a:.4g} +- {a_se:.2g}: the RSSI does not depend on distance in these data"
        )
    if (unit == "dbm" and a > 0) or (unit == "adc" and a < 0):
        raise CalibrationError(
            f"{who}fitted a = {a:.4g}: in {unit} the reading {expected} with distance, here it does the "
            "opposite (are the positions, the tx/rx columns or the unit right?)"
        )


def _positions_array(
    node_ids: npt.NDArray[np.int64], positions: Mapping[int, tuple[float, float]]
) -> FloatArray:
    missing = [int(i) for i in node_ids if int(i) not in positions]
    if missing:
        shown = ", ".join(map(str, missing[:10])) + (" ..." if len(missing) > 10 else "")
        raise CalibrationError(
            f"no known position for sensor(s) {shown}, which took part in the measurements"
        )
    return np.array([positions[int(i)] for i in node_ids], dtype=np.float64).reshape(-1, 2)


def infer_unit(samples: Iterable[SampleLike]) -> Unit:
    """The samples' kind when they all share one, else dBm (ADC readings need battery_mv then)."""
    kinds = {(s.kind or "dbm").lower() for s in samples}
    return "adc" if kinds == {"adc"} else "dbm"


def fit_calibration(
    samples: Iterable[SampleLike],
    positions: Mapping[int, tuple[float, float]],
    *,
    unit: Unit | None = None,
    per_sensor: bool = False,
    robust: bool = True,
    min_links_per_sensor: int = 4,
) -> CalibrationFit:
    """Fit eq. 1 for the network, and with ``per_sensor`` for every sensor, from samples at known positions.

    Parameters
    ----------
    samples : RSSI samples (``snapd.domain.Sample`` or any ``SampleLike``); ADC and dBm may be mixed
        when ``battery_mv`` allows the conversion
    positions : true positions by sensor id, metres
    unit : the calibration's unit; default: the samples' own kind when they share one
    per_sensor : also fit, for each sensor, its own ``a`` and ``c`` for the readings it measured and
        its transmitter's ``tx_offset_db`` (gauge: the offsets sum to 0), jointly in one linear fit
    min_links_per_sensor : a sensor that measured fewer links (or links all of one length) keeps the
        network's slope and gets only its own ``c``

    Raises
    ------
    CalibrationError : a sensor without position, too few links, a degenerate geometry or slope
    snapd.estimator.model.MeasurementError : a sample that cannot be converted to ``unit``
    """
    sample_list = list(samples)
    if not sample_list:
        raise CalibrationError("no samples to calibrate from")
    chosen: Unit = unit if unit is not None else infer_unit(sample_list)
    meas = Measurements.from_samples(sample_list, Calibration(unit=chosen))
    pos = _positions_array(meas.node_ids, positions)
    channel_offsets: dict[int, float] = {}
    skipped: tuple[int, ...] = ()
    raw = links = group_links(meas.n_nodes, meas.tx, meas.rx, meas.rssi, channel=meas.channel)
    if meas.channel is not None:
        channel_offsets, skipped = fit_channel_offsets(meas)
        shift = np.array([channel_offsets.get(int(k), 0.0) for k in meas.channel])
        links = group_links(meas.n_nodes, meas.tx, meas.rx, meas.rssi - shift, channel=meas.channel)
    d = distances(pos, links.tx, links.rx)
    if np.any(d <= 0.0):
        k = int(np.flatnonzero(d <= 0.0)[0])
        ids = (int(meas.node_ids[links.tx[k]]), int(meas.node_ids[links.rx[k]]))
        raise CalibrationError(f"sensors {ids[0]} and {ids[1]} are at the same position: distance 0")
    net = fit_path_loss(d, links.mean, unit=chosen, robust=robust)
    notes: list[str] = []
    sigma = net.sigma_db
    sensors: dict[int, SensorFit] = {}
    if per_sensor:
        sensors, sigma, sensor_notes = _fit_sensors(meas, links, d, chosen, robust, min_links_per_sensor)
        notes += sensor_notes
    channel_fit: ChannelFit | None = None
    if meas.channel is not None:
        per_link = links.channel_count().astype(np.float64)
        share = float(
            np.mean(np.where(per_link > 1, CHANNEL_SHARED + (1.0 - CHANNEL_SHARED) / per_link, 1.0))
        )
        channel_fit = ChannelFit(channel_offsets, sigma, float(per_link.mean()), skipped)
        sigma = sigma / math.sqrt(share)
    if sigma < SIGMA_FLOOR_DB:
        notes.append(f"sigma {sigma:.3g} raised to the floor {SIGMA_FLOOR_DB} (noise-free data?)")
        sigma = SIGMA_FLOOR_DB
    nodes = {
        i: NodeCalibration(a=f.a, c=f.c, tx_offset_db=f.tx_offset_db)
        for i, f in sensors.items()
        if f.c is not None or f.tx_offset_db
    }
    # The offsets moved every link's mean by about the same amount: c describes the links' means
    # as they were (a reader that knows no channel sees them so), and channel N's c is the line's
    # value for readings on N, so that c_N - c takes each channel onto it (the estimator's rule).
    lift = float(np.mean(raw.mean - links.mean)) if channel_offsets else 0.0
    cal = Calibration(
        unit=chosen,
        a=net.a,
        b=1.0,
        c=net.c + lift,
        sigma_db=sigma,
        nodes=nodes,
        channels={k: ChannelCalibration(c=net.c + v) for k, v in sorted(channel_offsets.items())},
    )
    outlier_idx = np.flatnonzero(np.abs(net.residuals) > OUTLIER_SIGMAS * max(net.sigma_db, 1e-12))
    outliers = tuple((int(meas.node_ids[links.tx[k]]), int(meas.node_ids[links.rx[k]])) for k in outlier_idx)
    return CalibrationFit(
        calibration=cal,
        network=net,
        unit=chosen,
        samples=int(meas.rssi.shape[0]),
        links=links.size,
        distance_range_m=(float(d.min()), float(d.max())),
        sigma_fast_db=math.sqrt(links.pooled_fast_variance()),
        outliers=outliers,
        sensors=sensors,
        notes=tuple(notes),
        channels=channel_fit,
    )


def fit_channel_offsets(meas: Measurements) -> tuple[dict[int, float], tuple[int, ...]]:
    """Each channel's offset from the (link, channel) means: ``m_lc = mu_l + o_c`` by least squares
    (alternating means), the offsets averaging to 0; no geometry, so neither the distances nor
    the line's fit can lean on them. Channels measured on fewer than MIN_LINKS_PER_CHANNEL links
    that were also measured on another channel get none (returned as skipped)."""
    assert meas.channel is not None
    n = meas.n_nodes
    key = meas.tx.astype(np.int64) * n + meas.rx
    pairs, inv = np.unique(np.stack([key, meas.channel], axis=1), axis=0, return_inverse=True)
    inv = np.asarray(inv).reshape(-1)
    m_lc = np.bincount(inv, weights=meas.rssi) / np.bincount(inv)
    links, link_of = np.unique(pairs[:, 0], return_inverse=True)
    labels, chan_of = np.unique(pairs[:, 1], return_inverse=True)
    per_link = np.bincount(link_of, minlength=links.shape[0])
    shared = per_link[link_of] > 1  # a (link, channel) whose link was measured on another channel too
    support = np.bincount(chan_of[shared], minlength=labels.shape[0])
    keep_chan = support >= MIN_LINKS_PER_CHANNEL
    skipped = tuple(int(c) for c in labels[~keep_chan])
    use = shared & keep_chan[chan_of]
    if not use.any():
        return {}, skipped
    lo, co, y = link_of[use], chan_of[use], m_lc[use]
    n_l, n_c = links.shape[0], labels.shape[0]
    count_l = np.maximum(np.bincount(lo, minlength=n_l), 1)
    count_c = np.maximum(np.bincount(co, minlength=n_c), 1)
    off = np.zeros(n_c)
    for _ in range(500):
        mu = np.bincount(lo, weights=y - off[co], minlength=n_l) / count_l
        new = np.bincount(co, weights=y - mu[lo], minlength=n_c) / count_c
        new[~keep_chan] = 0.0
        new[keep_chan] -= new[keep_chan].mean()
        done = bool(np.max(np.abs(new - off)) < 1e-9)
        off = new
        if done:
            break
    return {int(labels[k]): float(off[k]) for k in np.flatnonzero(keep_chan)}, skipped


def _fit_sensors(
    meas: Measurements,
    links: Links,
    d: FloatArray,
    unit: Unit,
    robust: bool,
    min_links: int,
) -> tuple[dict[int, SensorFit], float, list[str]]:
    """One linear fit ``s_ij = a_j log10 d + c_j + t_i`` (sum of t = 0): per-receiver a, c; per-tx offset."""
    n = meas.n_nodes
    logd = np.log10(d)
    notes: list[str] = []
    rx_count = np.bincount(links.rx, minlength=n)
    tx_count = np.bincount(links.tx, minlength=n)
    own_slope = np.zeros(n, dtype=bool)
    for j in range(n):
        mine = links.rx == j
        if rx_count[j] >= min_links and float(np.ptp(logd[mine])) >= MIN_LOG_SPREAD:
            own_slope[j] = True
    shared = [int(meas.node_ids[j]) for j in range(n) if rx_count[j] and not own_slope[j]]
    if shared:
        notes.append(
            f"sensor(s) {', '.join(map(str, shared))}: fewer than {min_links} links at different "
            "distances measured, so the network's slope a is used with their own c"
        )
    receivers = np.flatnonzero(rx_count > 0)
    transmitters = np.flatnonzero(tx_count > 0)
    a_col = {int(j): k for k, j in enumerate(np.flatnonzero(own_slope))}
    n_a = len(a_col) + (1 if shared else 0)
    c_col = {int(j): n_a + k for k, j in enumerate(receivers)}
    t_base = n_a + len(receivers)
    # Gauge: the transmit offsets sum to zero (the last transmitter's offset is minus the others').
    t_col = {int(i): t_base + k for k, i in enumerate(transmitters[:-1])}
    p = t_base + len(t_col)
    m = links.size
    X = np.zeros((m, p))
    for k in range(m):
        j, i = int(links.rx[k]), int(links.tx[k])
        X[k, a_col.get(j, n_a - 1)] = logd[k]
        X[k, c_col[j]] = 1.0
        if i in t_col:
            X[k, t_col[i]] = 1.0
        else:
            X[k, t_base:] = -1.0
    if m <= p:
        raise CalibrationError(
            f"{m} links for {p} per-sensor parameters: too few for a per-sensor calibration "
            "(use the network fit without --per-sensor)"
        )
    try:
        beta, _w, _cov, sigma = _irls(X, links.mean, robust=robust)
    except CalibrationError:
        raise CalibrationError(
            "the links do not separate each sensor's receive and transmit offsets "
            "(a per-sensor calibration needs sensors that both send and measure to several peers)"
        ) from None
    t_vals = np.zeros(n)
    for i, col in t_col.items():
        t_vals[i] = beta[col]
    if len(transmitters):
        t_vals[int(transmitters[-1])] = -sum(beta[col] for col in t_col.values())
    out: dict[int, SensorFit] = {}
    for j in range(n):
        node_id = int(meas.node_ids[j])
        a_j: float | None = None
        if own_slope[j]:
            a_j = float(beta[a_col[j]])
            _check_slope(a_j, 0.0, unit, who=f"sensor {node_id}: ")
        elif rx_count[j]:
            a_j = float(beta[n_a - 1])
        out[node_id] = SensorFit(
            node_id=node_id,
            a=a_j,
            c=float(beta[c_col[j]]) if j in c_col else None,
            tx_offset_db=float(t_vals[j]),
            links_measured=int(rx_count[j]),
            links_sent=int(tx_count[j]),
        )
    return out, sigma, notes
