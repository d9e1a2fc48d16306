"""The daemon's recursive estimator: eq. 11-14 after every RSSI_REPORT, as samples stream in.

State: the positions of the sensors localized so far (``[x_1, y_1, x_2, ...]`` in admission order)
and their joint covariance. The frame is the paper's (the three lowest ids of the first localized
group: the first at the origin, the second on +x, the third at y > 0; their fixed coordinates have
zero variance) or, with three or more anchors, absolute (anchors as priors).

**No false confidence from repeated samples.** Shadowing is static per link (docs/estimation.md):
after k samples a link's mean has variance ``sigma_static^2 + sigma_fast^2 / k``, never less than
``sigma_static^2``. Each link keeps its running mean and count; a new sample is applied as the
*increment* from (k-1 samples, old mean) to (k samples, new mean): a pseudo-measurement with
weight ``w_k - w_{k-1}`` (``w_k = 1 / var_k``) and value ``(w_k mean_k - w_{k-1} mean_{k-1}) /
(w_k - w_{k-1})``. In the linear case these increments telescope: after any number of samples
the filter equals the batch solve with each link's mean at its honest variance. Modelling each
link's shadowing as a state would be exact too, but adds a state per link (six per sensor at
degree 12) to a covariance that is already O(n^2). The price: a sensor that moves changes its
links' shadowing, so links of sensors declared moving are not pooled (each report is a fresh
measurement at the full variance) and their positions get process noise.

**Relinearization.** Each update is an iterated EKF step (``relinearize="iterated"``); every
``max(relinearize_every, 2n)`` reports, or once the state has grown by a quarter, the whole state
is re-solved (``relinearize``) from the link means (the sufficient statistics, not the raw
samples): Gauss-Newton with Huber's loss (IRLS weights per link, kept for the updates that
follow) and per-node offsets when the likelihood-ratio test keeps them (held between
relinearizations). The covariance is rebuilt there, as the inverse information at the new point,
every ``max(relinearize_every, 2n, n^2 / 125)`` reports (a dense O(n^3) inverse). The reported
covariances are scaled by the residual variance factor and the F quantile (``region_factor``);
up to 40 sensors also by the batch report's residual bootstrap, run at every covariance rebuild
(``node_scales``).

**Nodes mid-stream.** A sensor is admitted once it has links to ``min_links`` localized sensors
(three in 2-D: two leave a flip) that are not collinear; it starts at the multilaterated position
with a broad prior, and its links are then applied as measurements (never used twice). Once no
sensor can be admitted so, the waiting sensors that the localized ones fix only together are
admitted as a group (``recursive.admission``: rigid with the localized sensors pinned, each with
``min_links`` links into them and its group, the group linked to three localized sensors not in a
line), laid out by MDS-MAP / SMACOF fitted onto those and a robust local solve. Links reaching a
sensor before it is admitted wait in the link book and are applied when both ends are in the state.
Until then a sensor is reported at its neighbours' centroid, ``localizable: false`` with the flag
``too_few_links``. (Sequential admission alone, the paper's trilateration order, stalls on sparse
networks: 43 of 160 sensors by the end of a round where the batch solve fixes 151.)

**Bootstrap.** Samples are kept until some group of sensors can be laid out: a triangle grown by
sensors with three links into it. The start is the core estimator's MDS-MAP, put into the frame,
followed by a Gauss-Newton solve.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np

from snapd.estimator import offsets
from snapd.estimator.batch import resampling
from snapd.estimator.calibration import Calibration, units_per_db
from snapd.estimator.coordinates import procrustes, relative_frame
from snapd.estimator.limits import MULTI_START_LIMIT
from snapd.estimator.model import LN10, FloatArray, MeasurementError, SampleLike, rss_terms
from snapd.estimator.offsets import OFFSET_SIGMA_DB
from snapd.estimator.recursive.admission import RigidityCache, fixed_groups, place_group
from snapd.estimator.recursive.links import (
    LinkBook,
    LinkKey,
    core_group,
    flatness,
    multilaterate,
    report_samples,
)
from snapd.estimator.recursive.relinearize import FilterState, Relinearized, bootstrap_inflation, solve
from snapd.estimator.recursive.report import streaming_positions
from snapd.estimator.recursive.update import LowRankCovariance, update_columns
from snapd.estimator.results import Positions
from snapd.estimator.robust import HUBER_K
from snapd.estimator.starts import PairRanges, mds_map, smacof
from snapd.estimator.uncertainty import combined_dof, covariance_scale, region_factor

LinkMode = Literal["merge", "separate"]
# A start is computed from the very links the filter then applies: a prior as tight as the start's
# real error would count them twice, and the ellipses would hold the truth less often
# (benchmarks/recursive_coverage.py). Ten median ranges: a mere regularizer.
START_SIGMA_RANGES = 10.0
# The iterated update stops once an iteration moves no coordinate by more than this (0.1 mm: far
# below any position's uncertainty; iterating to 1e-9 m only burns time).
ITERATION_TOL_M = 1e-4
# ... or once it moves none by more than this fraction of the tightest touched coordinate's prior std
# (a twentieth of the uncertainty: further iterations change nothing the covariance could tell).
ITERATION_REL_TOL = 0.05
# Below this flatness (smallest / largest spread) a start or a set of peers counts as collinear.
FLAT_LIMIT = 0.05
Relinearize = Literal["never", "ekf", "iterated"]
OffsetsPolicy = Literal["auto", "on", "off"]
# Above 2 x this many sensors the covariance is rebuilt less often than the mean is relinearized:
# every max(relinearize_every, 2n, n^2 / COVARIANCE_REBUILD_DIVISOR) reports (its dense inverse costs
# O(n^3); the mean's sparse re-solve O(n)).
COVARIANCE_REBUILD_DIVISOR = 125
# A relinearization is also due once the state holds this many times the sensors of the last one.
GROWTH_RELINEARIZE = 1.25
# Gauss-Newton iterations from a fresh layout (a restart): far from the optimum on large networks.
RESTART_ITERATIONS = 50


@dataclass(frozen=True, slots=True)
class RecursiveOptions:
    """How the recursive estimator works.

    Attributes
    ----------
    link_mode : "merge" (both directions of a pair pool into one link: they share its shadowing) or
        "separate" (each direction its own link, each carrying the pair's static variance twice)
    sigma_fast_db : std of one sample around its link's mean (fast fading), dB
    relinearize : "iterated" (iterated EKF per update), "ekf" (one linearization per update),
        "never" (linearized once at the start: the linear RLS of eq. 11-14)
    iterations : iterations of the iterated update
    relinearize_every : a Gauss-Newton re-solve from the link means every max(this, 2n) reports; 0: never
    covariance_every : the covariance is rebuilt (a dense inverse) at a relinearization once this many
        reports have passed since the last rebuild; None: max(relinearize_every, 2n, n^2 / 125)
        (every relinearization up to 250 sensors)
    huber_k : Huber threshold on whitened link residuals in the relinearization (IRLS weights, kept
        per link until the next one); None: plain least squares
    offsets : per-node transmit/receive offsets estimated at the relinearization under the batch
        solve's robust prior (std ``offset_sigma_db``), held between relinearizations: "on", "off", or "auto" (kept when a likelihood-ratio
        test says they explain the data, like the batch solve's; tried up to 1000 sensors)
    process_noise_m2_per_s : random-walk variance growth of moving sensors, m^2/s per axis
    start_sigma_m : std of the prior on a start position (default: ten median ranges, at least 10 m)
    anchor_sigma_m : std of the anchor priors
    min_links : links to localized sensors before a sensor is admitted alone (and into the
        localized sensors and its group before one is admitted with a group)
    groups : sensors that no localized ones fix alone but a rigid group of them does are admitted
        together (``recursive.admission``); False: the paper's trilateration order only
    min_bootstrap : sensors in the first group before the filter starts (a noisy triangle can be
        laid out flat, and a flat start is a saddle the solve cannot leave)
    max_rank : down-dates buffered before they are folded into the covariance
    bootstrap : up to ``batch.resampling.BOOTSTRAP_LIMIT`` sensors (none moving), the batch report's
        residual bootstrap at every covariance rebuild: each sensor's block times the factor by
        which its replicates spread wider than the linearization says (``relinearize.bootstrap_inflation``)
    """

    link_mode: LinkMode = "merge"
    sigma_fast_db: float = 1.5
    relinearize: Relinearize = "iterated"
    iterations: int = 5
    relinearize_every: int = 20
    covariance_every: int | None = None
    huber_k: float | None = HUBER_K
    offsets: OffsetsPolicy = "auto"
    offset_sigma_db: float = OFFSET_SIGMA_DB
    process_noise_m2_per_s: float = 0.05
    start_sigma_m: float | None = None
    anchor_sigma_m: float = 0.01
    min_links: int = 3
    min_bootstrap: int = 4
    max_rank: int = 48
    bootstrap: bool = True
    groups: bool = True

    def __post_init__(self) -> None:
        if self.link_mode not in ("merge", "separate"):
            raise MeasurementError(f"link_mode {self.link_mode!r} is not merge or separate")
        if self.relinearize not in ("never", "ekf", "iterated"):
            raise MeasurementError(f"relinearize {self.relinearize!r} is not never, ekf or iterated")
        if not self.sigma_fast_db >= 0.0 or self.iterations < 1 or self.min_links < 2:
            raise MeasurementError("sigma_fast_db >= 0, iterations >= 1 and min_links >= 2 are needed")
        if self.process_noise_m2_per_s < 0.0 or not self.anchor_sigma_m > 0.0:
            raise MeasurementError("process noise must be >= 0 and anchor_sigma_m > 0")
        if self.offsets not in ("auto", "on", "off"):
            raise MeasurementError(f"offsets {self.offsets!r} is not auto, on or off")
        if self.huber_k is not None and not self.huber_k > 0.0:
            raise MeasurementError("huber_k must be > 0 (or None for least squares)")
        if not self.offset_sigma_db > 0.0:
            raise MeasurementError("offset_sigma_db must be positive")


class RecursiveEstimator:
    """Positions updated after every report; see the module docstring for the model.

    ``update(samples, t=...)`` after each RSSI_REPORT (its exchanges as samples, both directions);
    ``positions()`` at any time (stage "streaming"); ``relinearize()`` on demand.
    """

    def __init__(
        self,
        calibration: Calibration,
        *,
        anchors: Mapping[int, tuple[float, float]] | None = None,
        moving: Iterable[int] = (),
        options: RecursiveOptions | None = None,
    ) -> None:
        self.calibration = calibration
        self.options = options if options is not None else RecursiveOptions()
        self.anchors = dict(anchors or {})
        self.absolute = len(self.anchors) >= 3
        self.moving: set[int] = set(moving)
        static_var = calibration.sigma_db**2 * (2.0 if self.options.link_mode == "separate" else 1.0)
        self.book = LinkBook(
            calibration,
            symmetric=self.options.link_mode == "merge",
            static_var=static_var,
            fast_var=self.options.sigma_fast_db**2,
        )
        self.ids: list[int] = []
        self.index: dict[int, int] = {}
        self.x = np.zeros(0)
        self.P: LowRankCovariance | None = None
        self.fixed = np.zeros(0, dtype=bool)
        self.prior_mean = np.zeros(0)
        self.prior_var = np.zeros(0)
        self.x_lin = np.zeros(0)
        self.tx_offset = np.zeros(0)
        self.rx_offset = np.zeros(0)
        self.use_offsets = self.options.offsets == "on"
        # Factor on the reported covariances (the residual variance factor, never below 1, times the
        # F region's factor of its degrees of freedom).
        self.covariance_scale = 1.0
        self._residual_scale = 1.0
        self._residual_dof = 0.0
        # The bootstrap's factor per sensor (state order) and its degrees of freedom, from the last
        # covariance rebuild (sensors admitted since: 1 and 0).
        self._inflation = np.ones(0)
        self._inflation_dof = np.zeros(0)
        self.frame_ids: tuple[int, ...] = ()
        self.reports = 0
        self.relinearizations = 0
        self._since_relin = 0
        self._since_rebuild = 0
        self._t_last: float | None = None
        self._mds_size = 0  # links known at the last MDS restart (repeated when 25 % more)
        self._relin_size = 0  # sensors in the state at the last relinearization
        # (sensors in the state, links of the waiting sensors) when groups were last looked for.
        self._groups_tried: tuple[int, int] = (0, 0)
        self._rigidity_cache: RigidityCache = {}

    # -- construction from a known start (tests, warm restarts) ---------------------------------

    @classmethod
    def from_start(
        cls,
        calibration: Calibration,
        start: Mapping[int, tuple[float, float]],
        *,
        sigma_m: float,
        fixed: Iterable[tuple[int, int]] = (),
        options: RecursiveOptions | None = None,
    ) -> RecursiveEstimator:
        """A filter already holding ``start`` with prior std ``sigma_m``; ``fixed`` lists (id, axis) held.

        The start's prior counts in full in the updates but, like every start prior, 10⁻⁴ of it in
        a relinearization (``relinearize.START_PRIOR_INFLATION``): from a start near the truth a
        relinearization gives what the links alone say (the N = 160 stream of
        tests/estimator/recursive/test_update.py: 1.2 m streamed, 5.5-8.9 m relinearized, as the
        batch solve on the same samples; docs/benchmarks.md).
        """
        est = cls(calibration, options=options)
        est._set_state(list(start), np.array([start[i] for i in start], dtype=np.float64), sigma_m)
        for node_id, axis in fixed:
            est.fixed[2 * est.index[node_id] + axis] = True
        est.prior_var[est.fixed] = 0.0
        est.P = LowRankCovariance(np.diag(est.prior_var), max_rank=est.options.max_rank)
        est.frame_ids = tuple(sorted(start))[:3]
        return est

    def _set_state(self, ids: list[int], pos: FloatArray, sigma_m: float) -> None:
        self.ids = list(ids)
        self.index = {node_id: k for k, node_id in enumerate(ids)}
        self.x = pos.reshape(-1).astype(np.float64).copy()
        self.x_lin = self.x.copy()
        self.fixed = np.zeros(self.x.shape[0], dtype=bool)
        self.prior_mean = self.x.copy()
        self.prior_var = np.full(self.x.shape[0], sigma_m**2)
        self.tx_offset = np.zeros(len(ids))
        self.rx_offset = np.zeros(len(ids))

    # -- the stream --------------------------------------------------------------------------------

    def update(self, samples: Iterable[SampleLike], *, t: float | None = None) -> int:
        """Feed one report's samples (any number); returns how many link measurements were applied."""
        batch = list(samples)
        if not batch:
            return 0
        values = report_samples(batch, self.calibration)
        self._predict(t)
        touched: dict[LinkKey, None] = {}
        moving_values: dict[LinkKey, list[float]] = {}
        for tx, rx, value, channel in values:
            key = self.book.key(tx, rx)
            if tx in self.moving or rx in self.moving:
                self.book.see(tx, rx)
                moving_values.setdefault(key, []).append(value)
            else:
                self.book.add(key, value, tx, rx, channel)
                touched[key] = None
        for key, moved in moving_values.items():
            self.book.latest(key, float(np.mean(moved)))
        self.reports += 1
        if self.P is None:
            self._bootstrap()
            return 0
        applied = self._admit_pending()
        rows: list[tuple[LinkKey, float, float]] = []
        for key in touched:
            if key[0] in self.index and key[1] in self.index:
                inc = self.book.increment(key)
                if inc is not None:
                    rows.append((key, *inc))
        for key, moved in moving_values.items():
            if key[0] in self.index and key[1] in self.index:
                var = self.book.static_var + self.book.fast_var / len(moved)
                rows.append((key, float(np.mean(moved)), var))
        self._apply(rows)
        applied += len(rows)
        self._since_relin += 1
        self._since_rebuild += 1
        every = self.options.relinearize_every
        # Due after max(every, 2n) reports, or once the state has grown by a quarter: admissions are
        # sequential multilateration, and a round that reaches most sensors late (each active
        # sensor polls its neighbours in turn) would otherwise admit hundreds without a re-solve.
        grown = len(self.ids) >= GROWTH_RELINEARIZE * self._relin_size
        if (
            every
            and self.options.relinearize != "never"
            and self._since_relin >= every
            and (self._since_relin >= 2 * len(self.ids) or grown)
        ):
            self.relinearize(restart=self.book.size >= 1.25 * self._mds_size)
        return applied

    def _predict(self, t: float | None) -> None:
        if t is None:
            return
        if self._t_last is not None and self.P is not None and t > self._t_last:
            q = self.options.process_noise_m2_per_s * (t - self._t_last)
            idx = [2 * self.index[i] + a for i in self.moving if i in self.index for a in (0, 1)]
            if idx and q > 0.0:
                self.P.add_diagonal(np.asarray(idx, dtype=np.intp), np.full(len(idx), q))
        self._t_last = t if self._t_last is None else max(t, self._t_last)

    def _link_model(
        self, keys: list[LinkKey], nodes: list[int]
    ) -> Callable[[FloatArray], tuple[FloatArray, FloatArray]]:
        """Eq. 1 and its Jacobian for these links (``model.rss_links``), as a function of the state
        restricted to the columns of ``nodes`` (state indices, two columns each), dense."""
        local = {k: 2 * i for i, k in enumerate(nodes)}
        m, width = len(keys), 2 * len(nodes)
        # ``ends`` (2m, width): row 2r + e is +1 at the transmitter's coordinate e and -1 at the
        # receiver's, so ``ends.dot(xc)`` is ``p_tx - p_rx`` of every link (bit for bit: one
        # non-zero product minus another, the rest zeros) in one call instead of two gathers and a
        # subtraction, and ``(d_tx[:, :, None] * ends3).sum(1)`` is the Jacobian (each entry one
        # derivative, or its negation, plus zeros) without a scatter. Worked out once per report:
        # the iterated update evaluates the model about four times, and each numpy call costs ~1 us.
        ends = np.zeros((2 * m, width))
        for r, key in enumerate(keys):
            t, v = local[self.index[key[0]]], local[self.index[key[1]]]
            ends[2 * r, t] = ends[2 * r + 1, t + 1] = 1.0
            ends[2 * r, v] = ends[2 * r + 1, v + 1] = -1.0
        ends3 = ends.reshape(m, 2, width)
        # rss_links' per-link constants (0.5 a, a / ln 10 and c), once per report, in Python floats
        # (the same IEEE products and quotients as numpy's) and one array.
        consts = np.array([(0.5 * a, a / LN10, c) for a, c in (self.channel(key) for key in keys)])
        half_a, a_ln10, c = consts[:, 0], consts[:, 1], consts[:, 2]
        add = np.add.reduce

        def model(xc: FloatArray) -> tuple[FloatArray, FloatArray]:
            h, d_tx = rss_terms(ends.dot(xc).reshape(m, 2), half_a, a_ln10, c)
            return h, add(d_tx[:, :, None] * ends3, axis=1)

        return model

    def channel(self, key: LinkKey) -> tuple[float, float]:
        """``(a, c)`` of eq. 1 for this link, ``c`` including the estimated offsets of its ends
        (held between relinearizations)."""
        a, c = self.book.channel(key)
        if not self.use_offsets:
            return a, c
        u, v = self.index[key[0]], self.index[key[1]]
        if self.book.symmetric:
            return a, c + 0.5 * (
                self.tx_offset[u] + self.rx_offset[u] + self.tx_offset[v] + self.rx_offset[v]
            )
        return a, c + self.tx_offset[u] + self.rx_offset[v]

    def _apply(self, rows: list[tuple[LinkKey, float, float]]) -> None:
        if not rows or self.P is None:
            return
        keys = [r[0] for r in rows]
        z = np.array([r[1] for r in rows])
        R = np.array([r[2] for r in rows])  # the diagonal of R: independent links
        nodes = sorted({self.index[i] for key in keys for i in key})
        cols = np.array([2 * k + a for k in nodes for a in (0, 1)], dtype=np.intp)
        mode = self.options.relinearize
        model = self._link_model(keys, nodes)
        if mode == "never":
            x0 = self.x_lin[cols]
            h0, H0 = model(x0)

            def linear(xc: FloatArray) -> tuple[FloatArray, FloatArray]:
                return h0 + H0 @ (xc - x0), H0

            model = linear
        iterations = self.options.iterations if mode == "iterated" else 1
        self.x = update_columns(
            self.x,
            self.P,
            cols,
            model,
            z,
            R,
            iterations=iterations,
            tol=ITERATION_TOL_M,
            rel_tol=ITERATION_REL_TOL,
        )

    # -- bootstrap, admission, relinearization -------------------------------------------------------

    def _bootstrap(self) -> None:
        candidates = sorted(self.book.nodes - self.moving)
        core = core_group(candidates, self.book.neighbours, self.options.min_links)
        if len(core) < max(3, self.options.min_bootstrap):
            return
        if self.absolute and sum(1 for i in core if i in self.anchors) < 3:
            return
        if not self.absolute:
            self.frame_ids = tuple(core[:3])
        start = self._mds_start(core)
        if start is None:
            return  # wait for more sensors: a flat layout cannot be bent into 2-D by the solve
        members = set(core)
        d = [r for (u, v), r in self.book.ranges().items() if u in members and v in members]
        sigma = self.options.start_sigma_m or START_SIGMA_RANGES * max(1.0, float(np.median(d)))
        self._set_state(core, start, sigma)
        self._set_gauge()
        self.P = LowRankCovariance(np.diag(self.prior_var), max_rank=self.options.max_rank)
        self.relinearize(restart=False, covariance=True)
        self.x_lin = self.x.copy()
        self._admit_pending()

    def _mds_start(self, nodes: list[int]) -> FloatArray | None:
        """MDS-MAP refined by weighted SMACOF in the estimator's frame; None when it comes out flat."""
        starts = self._mds_starts(nodes, every=False)
        return starts[0] if starts else None

    def _mds_starts(self, nodes: list[int], *, every: bool) -> list[FloatArray]:
        """Layouts of these sensors' ranges in the estimator's frame, flat ones left out: MDS-MAP
        refined by weighted SMACOF (docs/estimation.md: one MDS start can mislead), and with ``every``
        also MDS-MAP itself and unweighted SMACOF (the batch solve's three starts)."""
        local = {node_id: k for k, node_id in enumerate(nodes)}
        pairs = [
            (local[u], local[v], d) for (u, v), d in self.book.ranges().items() if u in local and v in local
        ]
        ranges = PairRanges(
            n_nodes=len(nodes),
            i=np.array([p[0] for p in pairs], dtype=np.intp),
            j=np.array([p[1] for p in pairs], dtype=np.intp),
            d=np.array([p[2] for p in pairs], dtype=np.float64),
        )
        base = mds_map(ranges)
        layouts = [smacof(ranges, base)]
        if every:
            layouts += [base, smacof(ranges, base, weight_power=0.0)]
        return [self._framed(layout, nodes) for layout in layouts if flatness(layout) >= FLAT_LIMIT]

    def _framed(self, start: FloatArray, nodes: list[int]) -> FloatArray:
        """A layout of ``nodes`` put into the estimator's frame (anchors or the paper's trio)."""
        local = {node_id: k for k, node_id in enumerate(nodes)}
        if self.absolute:
            anchor_ids = [i for i in nodes if i in self.anchors]
            fit = procrustes(
                start[[local[i] for i in anchor_ids]], np.array([self.anchors[i] for i in anchor_ids])
            )
            return fit.apply(start)
        first, second, third = (local[i] for i in self.frame_ids)
        start = relative_frame(start, first, second, third).apply(start)
        start[first] = 0.0
        start[second, 1] = 0.0
        return start

    def _set_gauge(self) -> None:
        """Fixed coordinates (relative frame) or anchor priors (absolute frame)."""
        if self.absolute:
            for node_id, xy in self.anchors.items():
                if node_id in self.index:
                    k = 2 * self.index[node_id]
                    self.prior_mean[k : k + 2] = xy
                    self.prior_var[k : k + 2] = self.options.anchor_sigma_m**2
            return
        first, second = self.frame_ids[0], self.frame_ids[1]
        self.fixed[2 * self.index[first] : 2 * self.index[first] + 2] = True
        self.fixed[2 * self.index[second] + 1] = True
        self.prior_var[self.fixed] = 0.0

    def _admit_pending(self) -> int:
        """Admit every sensor with enough links into the state; returns the measurements applied.

        Alone (``min_links`` links to localized sensors that are not collinear: multilateration),
        or, once no sensor can be admitted alone, in a group the localized sensors hold rigidly
        (``admission.fixed_groups``). The links are the book's, whenever they arrived: a link to a
        sensor not yet localized waits there and is applied when both ends are in the state.
        """
        applied = 0
        progress = len(self.book.nodes) > len(self.index)  # else nobody waits (the common case)
        while progress:
            progress = False
            for node_id in sorted(self.book.nodes - set(self.index)):
                peers = [p for p in self.book.neighbours(node_id) if p in self.index]
                if len(peers) < self.options.min_links:
                    continue
                pts = self.x.reshape(-1, 2)[[self.index[p] for p in peers]]
                if flatness(pts) < FLAT_LIMIT:
                    continue  # collinear peers leave a mirror ambiguity: wait for another
                applied += self._admit(node_id, peers)
                progress = True
            if not progress and self.options.groups:
                admitted = self._admit_groups()
                applied += admitted
                progress = admitted > 0
        return applied

    def _admit_groups(self) -> int:
        """Admit the groups of waiting sensors the state fixes together; the measurements applied.

        A group already found not fixed is not tried again until its sensors have more links.
        """
        waiting = self.book.nodes - set(self.index) - self.moving
        linked = [u for u in waiting if any(p in self.index for p in self.book.neighbours(u))]
        if not linked:
            return 0
        signature = (len(self.index), sum(len(self.book.neighbours(u)) for u in waiting))
        if signature == self._groups_tried:
            return 0
        self._groups_tried = signature
        groups = fixed_groups(
            waiting,
            self.index,
            self.book.neighbours,
            min_links=self.options.min_links,
            cache=self._rigidity_cache,
        )
        applied = 0
        for group in groups:
            members = set(group)
            ring = sorted({p for u in group for p in self.book.neighbours(u) if p in self.index})
            xy = self.x.reshape(-1, 2)
            if flatness(xy[[self.index[p] for p in ring]]) < FLAT_LIMIT:
                continue  # a collinear ring leaves the whole group a mirror image
            near = members | set(ring)
            pairs = {self.book.pair(u, p) for u in near for p in self.book.neighbours(u) if p in near}
            ranges = {pair: self.book.pair_range(*pair) for pair in pairs}
            gains = {
                pair: abs(self.book.channel(pair)[0]) / self.calibration.sigma_db
                for pair in ranges
                if pair[0] in members or pair[1] in members
            }
            known = {p: xy[self.index[p]].copy() for p in ring}
            placed = place_group(group, known, ranges, gains)
            d = [ranges[pair] for pair in gains]
            sigma = self.options.start_sigma_m or START_SIGMA_RANGES * max(1.0, float(np.median(d)))
            for node_id, guess in zip(group, placed, strict=True):
                self._grow(node_id, guess, sigma)
            rows = [
                row
                for u in group
                for p in self.book.neighbours(u)
                if p in self.index and (p not in members or p > u)
                for row in self._pending_rows(u, p)
            ]
            self._apply(rows)
            applied += len(rows)
        return applied

    def _admit(self, node_id: int, peers: list[int]) -> int:
        pts = np.array([self.x[2 * self.index[p] : 2 * self.index[p] + 2] for p in peers])
        d = np.array([self.book.pair_range(node_id, p) for p in peers])
        guess = multilaterate(pts, d)
        sigma = self.options.start_sigma_m or START_SIGMA_RANGES * max(1.0, float(np.median(d)))
        self._grow(node_id, guess, sigma)
        rows = [row for p in peers for row in self._pending_rows(node_id, p)]
        self._apply(rows)
        return len(rows)

    def _pending_rows(self, u: int, v: int) -> list[tuple[LinkKey, float, float]]:
        """The measurements of the pair (u, v) not yet applied, as ``_apply`` takes them."""
        rows = []
        for k in self.book.keys_of_pair(self.book.pair(u, v)):
            inc = self.book.increment(k)
            if inc is not None:
                rows.append((k, *inc))
        return rows

    def _grow(self, node_id: int, guess: FloatArray, sigma: float) -> None:
        """One more sensor in the state at ``guess`` with prior std ``sigma`` (an anchor's own)."""
        assert self.P is not None
        self.P.grow(np.full(2, sigma**2))
        self.ids.append(node_id)
        self.index[node_id] = len(self.ids) - 1
        self.x = np.concatenate([self.x, guess])
        self.x_lin = np.concatenate([self.x_lin, guess])
        self.fixed = np.concatenate([self.fixed, [False, False]])
        self.prior_mean = np.concatenate([self.prior_mean, guess])
        self.prior_var = np.concatenate([self.prior_var, [sigma**2, sigma**2]])
        self.tx_offset = np.concatenate([self.tx_offset, [0.0]])
        self.rx_offset = np.concatenate([self.rx_offset, [0.0]])
        if self.absolute and node_id in self.anchors:
            self.prior_mean[-2:] = self.anchors[node_id]
            self.prior_var[-2:] = self.options.anchor_sigma_m**2
            self.P.add_diagonal(
                np.arange(self.P.size - 2, self.P.size, dtype=np.intp),
                np.full(2, self.options.anchor_sigma_m**2 - sigma**2),
            )
            self.x[-2:] = self.anchors[node_id]

    def relinearize(self, *, restart: bool = True, covariance: bool | None = None) -> None:
        """Robust Gauss-Newton from the link means and the priors (``relinearize.solve``); the
        covariance rebuilt from the new information when due (``covariance``: force or skip).

        With ``restart`` also from a fresh MDS-MAP + SMACOF layout of all link means, keeping the
        better likelihood (the periodic relinearizations restart only when the number of links has
        grown by a quarter since the last restart); with offsets "auto" the likelihood-ratio test
        on them is repeated then too. The IRLS weights found become the links' weights for the
        updates that follow whenever the covariance is rebuilt (they must agree with it).
        """
        if self.P is None:
            return
        moving_idx = [self.index[i] for i in self.moving if i in self.index]
        dense = self.P.dense() if moving_idx else None  # only moving sensors' marginals are needed
        rebuild = covariance if covariance is not None else self._since_rebuild >= self._rebuild_every()
        state = self._filter_state()
        best = self._solve(state, dense, moving_idx, offsets=self.use_offsets)
        moved = False
        if restart and not moving_idx and len(self.ids) > 4:
            best, moved = self._restart(state, dense, best)
            if self.options.offsets == "auto" and self._offsets_testable():
                best, flipped = self._test_offsets(state, dense, best)
                moved = moved or flipped
        self._take(best)
        if rebuild or moved:
            final = self._solve(
                self._filter_state(),
                dense,
                moving_idx,
                offsets=self.use_offsets,
                covariance=True,
                iterations=0,
            )
            assert final.P is not None
            self.P.replace(final.P)
            self.book.set_weights(final.keys, final.weights)
            self._since_rebuild = 0
            self._resample(final, moving_idx)
        self.relinearizations += 1
        self._since_relin = 0
        self._relin_size = len(self.ids)

    def _resample(self, final: Relinearized, moving_idx: list[int]) -> None:
        """The bootstrap's per-sensor factors at this covariance rebuild (``options.bootstrap``)."""
        n = len(self.ids)
        self._inflation, self._inflation_dof = np.ones(n), np.zeros(n)
        if not self.options.bootstrap or moving_idx or n > resampling.BOOTSTRAP_LIMIT or self.P is None:
            return
        # The rebuilt covariance's 2x2 blocks (``self.P`` holds ``final.P`` and no down-dates yet).
        blocks = self.P.node_blocks() * self._residual_scale
        self._inflation, self._inflation_dof = bootstrap_inflation(
            self.book,
            self._filter_state(),
            final,
            blocks,
            offsets=self.use_offsets,
            offset_sigma_db=self._offset_sigma(),
            huber_k=self.options.huber_k,
            replicates=resampling.REPLICATES,
            iterations=resampling.REPLICATE_ITERATIONS,
        )

    def _offset_sigma(self) -> float:
        """The offsets' prior std (``options.offset_sigma_db``) in the readings' unit."""
        return self.options.offset_sigma_db * abs(units_per_db(self.calibration.unit))

    def node_scales(self) -> FloatArray:
        """Per sensor (state order) the factor on its 2x2 block of ``covariance()`` in the report:
        the residual variance factor, the bootstrap's inflation (where it ran) and the F region's
        factor of their combined degrees of freedom (``covariance_scale`` where it did not run)."""
        n = len(self.ids)
        k = min(n, self._inflation.shape[0])
        inflation, dof = np.ones(n), np.zeros(n)
        inflation[:k], dof[:k] = self._inflation[:k], self._inflation_dof[:k]
        # One F quantile per distinct degrees of freedom (a few values: 0 and the bootstrap's), not
        # one per sensor (1000 sensors: 1.2 ms of every ``positions()``).
        distinct, where = np.unique(dof, return_inverse=True)
        region = np.array([region_factor(combined_dof(self._residual_dof, d)) for d in distinct.tolist()])
        region = region[where.reshape(-1)] if n else np.ones(0)
        return np.asarray(self._residual_scale * inflation * region, dtype=np.float64)

    def _solve(
        self,
        state: FilterState,
        dense: FloatArray | None,
        moving_idx: list[int],
        *,
        offsets: bool,
        start: FloatArray | None = None,
        covariance: bool = False,
        iterations: int = 15,
    ) -> Relinearized:
        """``relinearize.solve`` of the link book with this estimator's loss and offsets' prior."""
        return solve(
            self.book,
            state,
            dense,
            moving_idx,
            start=start,
            offsets=offsets,
            huber_k=self.options.huber_k,
            offset_sigma_db=self._offset_sigma(),
            covariance=covariance,
            iterations=iterations,
        )

    def _restart(
        self, state: FilterState, dense: FloatArray | None, best: Relinearized
    ) -> tuple[Relinearized, bool]:
        """Solves from fresh layouts of all link means; the best likelihood, and whether it moved.

        The sequence of admissions is the paper's trilateration, the weakest start
        (docs/estimation.md). Repeated only once the links have grown by a quarter: it costs far
        more than a step.
        """
        self._mds_size = self.book.size
        moved = False
        for start in self._mds_starts(self.ids, every=len(self.ids) <= MULTI_START_LIMIT):
            other = self._solve(
                state,
                dense,
                [],
                offsets=self.use_offsets,
                start=start.reshape(-1),
                iterations=RESTART_ITERATIONS,
            )
            if other.cost < best.cost:
                best, moved = other, True
        return best, moved

    def _test_offsets(
        self, state: FilterState, dense: FloatArray | None, best: Relinearized
    ) -> tuple[Relinearized, bool]:
        """The offsets' likelihood-ratio test (``offsets.significant``) from the best solve: the solve
        with or without them that it keeps, and whether that flipped ``use_offsets``."""
        flipped = self._solve(state, dense, [], offsets=not self.use_offsets, start=best.x)
        with_off, without = (best, flipped) if self.use_offsets else (flipped, best)
        keep = offsets.significant(
            with_off.cost, without.cost, offsets.identifiable(len(self.ids), self.book.symmetric)
        )
        if keep == self.use_offsets:
            return best, False
        self.use_offsets = keep
        return (with_off if keep else without), True

    def _filter_state(self) -> FilterState:
        anchored = (
            np.repeat([node_id in self.anchors for node_id in self.ids], 2)
            if self.absolute
            else np.zeros(self.x.shape[0], dtype=bool)
        )
        return FilterState(
            index=self.index,
            x=self.x,
            fixed=self.fixed,
            prior_mean=self.prior_mean,
            prior_var=self.prior_var,
            anchored=anchored,
            tx_offset=self.tx_offset,
            rx_offset=self.rx_offset,
        )

    def _take(self, result: Relinearized) -> None:
        self.x = result.x
        self.tx_offset, self.rx_offset = result.tx_offset, result.rx_offset
        scale = covariance_scale(result.residuals, self.options.huber_k, unknowns=result.unknowns)
        self._residual_scale = scale
        self._residual_dof = float(result.residuals.shape[0] - result.unknowns)
        self.covariance_scale = scale * region_factor(self._residual_dof)

    def _rebuild_every(self) -> int:
        if self.options.covariance_every is not None:
            return self.options.covariance_every
        n = len(self.ids)
        return max(self.options.relinearize_every, 2 * n, n * n // COVARIANCE_REBUILD_DIVISOR)

    def _offsets_testable(self) -> bool:
        """``offsets.testable`` on the links between sensors in the state."""
        inside = set(self.index)
        degrees = [len(self.book.neighbours(i) & inside) for i in self.ids]
        return offsets.testable(degrees, sum(degrees) // 2)

    # -- results -----------------------------------------------------------------------------------

    def covariance(self) -> FloatArray:
        """The full state covariance, (2n, 2n), in state order (``ids``)."""
        return self.P.dense() if self.P is not None else np.zeros((0, 0))

    def positions(self) -> Positions:
        """The current estimate as the core's ``Positions`` (stage "streaming")."""
        # Only the 2x2 blocks: a full copy of P per report would cost O(n^2) memory traffic each time.
        blocks = self.P.node_blocks() if self.P is not None else np.zeros((0, 2, 2))
        # The residual variance factor of the last relinearization (never below 1): heavier residuals
        # than the calibration's sigma widen the ellipses, as in the batch report; and the bootstrap's
        # inflation and the F region's factor (``node_scales``).
        blocks = blocks * self.node_scales()[: blocks.shape[0], None, None]
        info = {
            "method": "recursive",
            "reports": self.reports,
            "relinearizations": self.relinearizations,
            "frame_nodes": list(self.frame_ids),
            "localized": len(self.ids),
            "covariance_scale": self.covariance_scale,
            "offsets": self.use_offsets,
        }
        return streaming_positions(
            self.book,
            self.index,
            self.x,
            blocks,
            frame_ids=self.frame_ids,
            absolute=self.absolute,
            moving=self.moving,
            info=info,
        )
