"""The daemon's recursive estimator: batch equivalence, pure == class, the static floor, moving and
late sensors, frames, bad input."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from benchmarks.synthetic import Network, make_network, reports
from snapd.domain import Sample
from snapd.estimator import (
    Calibration,
    MeasurementError,
    Positions,
    RecursiveEstimator,
    RecursiveOptions,
    locate,
)
from snapd.estimator.coordinates import aligned_rmse, relative_frame
from snapd.estimator.model import Links, link_channel, predict_rssi, rssi_jacobian
from snapd.estimator.recursive.links import LinkBook, report_values
from snapd.estimator.recursive.update import update
from snapd.estimator.uncertainty import region_factor

FIXED = ((1, 0), (1, 1), (2, 1))  # the relative frame: sensor 1 at the origin, sensor 2 on +x


def _framed_truth(net: Network) -> dict[int, tuple[float, float]]:
    ids = sorted(net.positions)
    pts = np.array([net.positions[i] for i in ids])
    out = relative_frame(pts, 0, 1, 2).apply(pts)
    return {i: (float(out[k, 0]), float(out[k, 1])) for k, i in enumerate(ids)}


def _start(net: Network, rng: np.random.Generator, noise_m: float) -> dict[int, tuple[float, float]]:
    truth = _framed_truth(net)
    start = {}
    for i in sorted(truth):
        dx, dy = rng.normal(0.0, noise_m, 2)
        start[i] = (truth[i][0] + float(dx), truth[i][1] + float(dy))
    start[1] = (0.0, 0.0)
    start[2] = (start[2][0], 0.0)
    return start


def _pair_links(net: Network, ids: list[int]) -> tuple[Links, np.ndarray]:
    """Every pair's pooled mean and count (the merge mode), as model.Links, and the node ids."""
    index = {i: k for k, i in enumerate(ids)}
    acc: dict[tuple[int, int], list[float]] = {}
    for s in net.samples:
        acc.setdefault((min(s.tx, s.rx), max(s.tx, s.rx)), []).append(s.rssi)
    keys = sorted(acc)
    links = Links(
        n_nodes=len(ids),
        tx=np.array([index[k[0]] for k in keys], dtype=np.intp),
        rx=np.array([index[k[1]] for k in keys], dtype=np.intp),
        mean=np.array([np.mean(acc[k]) for k in keys]),
        count=np.array([len(acc[k]) for k in keys], dtype=np.int64),
        spread=np.zeros(len(keys)),
        symmetric=np.ones(len(keys), dtype=bool),
    )
    return links, np.array(ids, dtype=np.int64)


def test_recursive_without_relinearization_equals_the_batch_linear_solve() -> None:
    net = make_network(8, sigma_db=2.0, sigma_fast_db=1.0, polls=3, seed=3)
    start = _start(net, np.random.default_rng(4), 0.5)
    opts = RecursiveOptions(relinearize="never", relinearize_every=0, sigma_fast_db=1.0)
    est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, fixed=FIXED, options=opts)
    for report in reports(net):
        est.update(report)
    ids = sorted(start)
    links, node_ids = _pair_links(net, ids)
    ch = link_channel(links, net.calibration, node_ids)
    x0 = np.array([start[i] for i in ids])
    r = links.mean - predict_rssi(x0, links, ch)
    H = rssi_jacobian(x0, links, ch).toarray()
    var = net.calibration.sigma_db**2 + 1.0 / links.count
    free = np.ones(2 * len(ids), dtype=bool)
    free[[0, 1, 3]] = False
    Hf = H[:, free]
    info = np.eye(int(free.sum())) / 4.0 + Hf.T @ (Hf / var[:, None])
    P_batch = np.linalg.inv(info)
    x_batch = x0.reshape(-1).copy()
    x_batch[free] += P_batch @ (Hf.T @ (r / var))
    np.testing.assert_allclose(est.x, x_batch, atol=1e-9)
    np.testing.assert_allclose(est.covariance()[np.ix_(free, free)], P_batch, atol=1e-9)
    assert np.all(est.covariance()[~free] == 0.0)


def test_pure_functions_equal_the_stateful_class() -> None:
    net = make_network(7, sigma_db=2.0, sigma_fast_db=1.5, polls=2, seed=5)
    start = _start(net, np.random.default_rng(6), 0.3)
    opts = RecursiveOptions(relinearize="ekf", relinearize_every=0, sigma_fast_db=1.5)
    est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=1.5, fixed=FIXED, options=opts)
    ids = sorted(start)
    index = {i: k for k, i in enumerate(ids)}
    x = np.array([start[i] for i in ids]).reshape(-1)
    P = np.diag(np.where(np.isin(np.arange(2 * len(ids)), [0, 1, 3]), 0.0, 1.5**2))
    book = LinkBook(net.calibration, symmetric=True, static_var=4.0, fast_var=1.5**2)
    for report in reports(net):
        est.update(report)
        keys = []
        for s in report:
            key = book.key(s.tx, s.rx)
            book.add(key, s.rssi, s.tx, s.rx)
            if key not in keys:
                keys.append(key)
        rows = [(k, *inc) for k in keys if (inc := book.increment(k)) is not None]
        pos = x.reshape(-1, 2)
        links = Links(
            n_nodes=len(ids),
            tx=np.array([index[k[0]] for k, _, _ in rows], dtype=np.intp),
            rx=np.array([index[k[1]] for k, _, _ in rows], dtype=np.intp),
            mean=np.zeros(len(rows)),
            count=np.ones(len(rows), dtype=np.int64),
            spread=np.zeros(len(rows)),
            symmetric=np.ones(len(rows), dtype=bool),
        )
        ch = link_channel(links, net.calibration, np.array(ids, dtype=np.int64))
        z = np.array([v for _, v, _ in rows])
        R = np.diag([var for _, _, var in rows])
        H = rssi_jacobian(pos, links, ch).toarray()
        x, P = update(x, P, z, R, H, hx=predict_rssi(pos, links, ch))
    np.testing.assert_allclose(est.x, x, atol=1e-9)
    np.testing.assert_allclose(est.covariance(), P, atol=1e-9)


def test_repeated_samples_never_shrink_the_covariance_below_the_static_floor() -> None:
    sigma, fast = 3.0, 2.0
    results = {}
    for polls in (1, 40):
        net = make_network(6, sigma_db=sigma, sigma_fast_db=fast, polls=polls, seed=7)
        start = _framed_truth(net)
        opts = RecursiveOptions(relinearize="never", relinearize_every=0, sigma_fast_db=fast)
        est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=3.0, fixed=FIXED, options=opts)
        for report in reports(net):
            est.update(report)
        results[polls] = est.covariance()
    ids = sorted(start)
    links, node_ids = _pair_links(net, ids)
    ch = link_channel(links, net.calibration, node_ids)
    free = np.ones(2 * len(ids), dtype=bool)
    free[[0, 1, 3]] = False
    Hf = rssi_jacobian(np.array([start[i] for i in ids]), links, ch).toarray()[:, free]

    def cov(link_var: float) -> np.ndarray:
        return np.asarray(np.linalg.inv(np.eye(int(free.sum())) / 9.0 + Hf.T @ Hf / link_var))

    floor = cov(sigma**2)  # infinitely many samples of every link: only the static part is left
    many = results[40][np.ix_(free, free)]
    one = results[1][np.ix_(free, free)]
    assert np.linalg.eigvalsh(many - floor).min() > -1e-9
    assert np.trace(many) < np.trace(one)  # the fast part does average out
    # Treating the 160 samples per pair as independent would claim far more than the floor:
    naive = cov((sigma**2 + fast**2) / 160)
    assert np.trace(naive) < 0.2 * np.trace(floor)


def _bootstrapped(net: Network, opts: RecursiveOptions | None = None, **kw: object) -> RecursiveEstimator:
    est = RecursiveEstimator(net.calibration, options=opts, **kw)  # type: ignore[arg-type]
    for report in reports(net):
        est.update(report)
    return est


def _xy(p: Positions, ids: list[int]) -> np.ndarray:
    nodes = p.by_id()
    return np.array([(nodes[i].x, nodes[i].y) for i in ids])


@pytest.mark.slow
def test_a_streamed_round_is_localized_about_as_well_as_the_batch_solve() -> None:
    net = make_network(15, sigma_db=2.0, sigma_fast_db=1.0, polls=2, seed=8)
    est = _bootstrapped(net)
    p = est.positions()
    ids = sorted(net.positions)
    truth = np.array([net.positions[i] for i in ids])
    assert isinstance(p, Positions)
    assert p.frame == "relative"
    assert p.stage == "streaming"
    assert all(n.localizable for n in p.nodes)
    nodes = p.by_id()
    assert (nodes[1].x, nodes[1].y) == (0.0, 0.0)
    assert nodes[1].cov == ((0.0, 0.0), (0.0, 0.0))
    assert nodes[2].y == 0.0
    assert nodes[3].y > 0.0
    batch = locate(net.samples, net.calibration)
    rls = aligned_rmse(_xy(p, ids), truth)
    assert rls < 1.25 * aligned_rmse(_xy(batch, ids), truth)
    assert rls < 1.5


def test_a_sensor_that_joins_mid_stream_is_flagged_then_localized() -> None:
    net = make_network(9, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=9)
    est = RecursiveEstimator(net.calibration)
    late = [r for r in reports(net) if any(9 in (s.tx, s.rx) for s in r)]
    for r in reports(net):
        if r not in late:
            est.update(r)
    assert 9 not in {n.id for n in est.positions().nodes}
    by_peer: dict[int, list[Sample]] = {}
    for s in net.samples:
        if 9 in (s.tx, s.rx):
            by_peer.setdefault(s.rx if s.tx == 9 else s.tx, []).append(s)
    est.update(by_peer[1])
    nine = est.positions().by_id()[9]
    assert not nine.localizable
    assert "too_few_links" in nine.flags
    assert math.isfinite(nine.x)
    assert math.isfinite(nine.y)
    assert math.isfinite(nine.cov[0][0])
    for peer in (2, 3, 4, 5):
        est.update(by_peer[peer])
    p = est.positions()
    nine = p.by_id()[9]
    assert nine.localizable
    assert nine.flags == ()
    ids = sorted(net.positions)
    truth = np.array([net.positions[i] for i in ids])
    assert aligned_rmse(_xy(p, ids), truth) < 1.0


@pytest.mark.slow
def test_a_moving_sensor_is_tracked() -> None:
    rng = np.random.default_rng(10)
    anchors_net = make_network(6, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=11, spacing_m=4.0)
    fixed_pos = anchors_net.positions
    cal = anchors_net.calibration

    def run(moving: bool) -> float:
        opts = RecursiveOptions(process_noise_m2_per_s=0.05 if moving else 0.0)
        est = RecursiveEstimator(cal, moving={7} if moving else (), options=opts)
        for r in reports(anchors_net):
            est.update(r, t=0.0)
        frame = relative_frame(np.array([fixed_pos[i] for i in (1, 2, 3)]), 0, 1, 2)
        errors = []
        for step in range(120):
            t = float(step)
            true7 = np.array([1.0, 1.0]) + np.array([0.05, 0.04]) * t
            for peer in (1 + step % 6, 1 + (step + 2) % 6, 1 + (step + 4) % 6):
                d = max(math.dist(true7, fixed_pos[peer]), 0.1)
                mean = cal.c + cal.a * math.log10(d)
                est.update(
                    [
                        Sample(7, peer, mean + float(rng.normal(0.0, 1.2))),
                        Sample(peer, 7, mean + float(rng.normal(0.0, 1.2))),
                    ],
                    t=t,
                )
            if step >= 100:
                framed = frame.apply(true7.reshape(1, 2))[0]
                node = est.positions().by_id()[7]
                errors.append(math.hypot(node.x - framed[0], node.y - framed[1]))
        return float(np.mean(errors))

    tracked, frozen = run(True), run(False)
    assert tracked < 1.0
    assert tracked < 0.5 * frozen


def test_anchors_give_the_absolute_frame() -> None:
    net = make_network(12, sigma_db=1.5, sigma_fast_db=0.5, polls=2, seed=12)
    anchors = {i: net.positions[i] for i in (1, 2, 3, 4)}
    est = _bootstrapped(net, anchors=anchors)
    p = est.positions()
    assert p.frame == "absolute"
    nodes = p.by_id()
    for i, (x, y) in anchors.items():
        assert math.hypot(nodes[i].x - x, nodes[i].y - y) < 0.05
    err = [math.dist((nodes[i].x, nodes[i].y), net.positions[i]) for i in range(5, 13)]
    assert float(np.sqrt(np.mean(np.square(err)))) < 2.0


def test_bad_input_and_early_positions() -> None:
    cal = Calibration()
    est = RecursiveEstimator(cal)
    assert est.update([]) == 0
    with pytest.raises(MeasurementError, match="not a finite number"):
        est.update([Sample(1, 2, math.nan)])
    with pytest.raises(MeasurementError, match="link_mode"):
        RecursiveOptions(link_mode="average")  # type: ignore[arg-type]
    with pytest.raises(MeasurementError, match="relinearize"):
        RecursiveOptions(relinearize="sometimes")  # type: ignore[arg-type]
    with pytest.raises(MeasurementError, match="offset_sigma_db"):
        RecursiveOptions(offset_sigma_db=0.0)
    est.update([Sample(1, 2, -50.0), Sample(2, 1, -51.0)])
    p = est.positions()
    assert {n.id for n in p.nodes} == {1, 2}
    assert all(not n.localizable and "too_few_links" in n.flags for n in p.nodes)
    assert all(math.isfinite(n.x) and math.isfinite(n.y) for n in p.nodes)


def test_separate_directions_carry_no_more_information_than_the_merged_pair() -> None:
    net = make_network(6, sigma_db=2.0, sigma_fast_db=0.0, polls=3, seed=13)
    start = _framed_truth(net)
    covs = {}
    for mode in ("merge", "separate"):
        opts = RecursiveOptions(link_mode=mode, relinearize="never", relinearize_every=0, sigma_fast_db=0.0)
        est = RecursiveEstimator.from_start(net.calibration, start, sigma_m=2.0, fixed=FIXED, options=opts)
        for report in reports(net):
            est.update(report)
        covs[mode] = est.covariance()
    # Both directions share the pair's static shadowing: two links at twice the variance each.
    np.testing.assert_allclose(covs["separate"], covs["merge"], atol=1e-9)


def _streamed(net: Network, samples: list[Sample], opts: RecursiveOptions) -> RecursiveEstimator:
    est = RecursiveEstimator(net.calibration, options=opts)
    for k in range(0, len(samples), 6):
        est.update(samples[k : k + 6])
    est.relinearize()
    return est


def _rmse(est: RecursiveEstimator, net: Network) -> float:
    ids = sorted(net.positions)
    return aligned_rmse(_xy(est.positions(), ids), np.array([net.positions[i] for i in ids]))


def test_a_biased_sensor_gets_its_offset_and_the_others_none() -> None:
    net = make_network(15, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=21)
    biased = [
        replace(s, rssi=s.rssi + (5.0 if 5 in (s.tx, s.rx) else 0.0)) for s in net.samples
    ]  # sensor 5 transmits and receives 5 dB hot: every link of it reads 5 dB high
    found = _streamed(net, biased, RecursiveOptions(sigma_fast_db=0.5))
    plain = _streamed(net, biased, RecursiveOptions(sigma_fast_db=0.5, offsets="off"))
    assert found.use_offsets  # the likelihood-ratio test keeps them
    offset = dict(zip(found.ids, found.tx_offset.tolist(), strict=True))
    assert abs(offset[5] - 5.0) < 1.0
    others = np.array([v for i, v in offset.items() if i != 5])
    assert float(np.sqrt(np.mean(others**2))) < 0.7  # noise: 14 links of 1 dB each, traded with geometry
    assert float(np.abs(others).max()) < 0.3 * offset[5]
    assert _rmse(found, net) < 0.7 * _rmse(plain, net)
    assert found.positions().info["offsets"] is True
    # On the same network without a bias the test leaves them out.
    unbiased = _streamed(net, net.samples, RecursiveOptions(sigma_fast_db=0.5))
    assert not unbiased.use_offsets
    assert not unbiased.tx_offset.any()


def test_huber_weights_a_corrupted_link_down_and_the_updates_use_its_weight() -> None:
    net = make_network(12, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=22)
    bad = (3, 8)
    corrupted = [
        replace(s, rssi=s.rssi - (15.0 if (min(s.tx, s.rx), max(s.tx, s.rx)) == bad else 0.0))
        for s in net.samples
    ]  # a link behind a wall: 15 sigma low
    robust = _streamed(net, corrupted, RecursiveOptions(sigma_fast_db=0.5, offsets="off"))
    plain = _streamed(net, corrupted, RecursiveOptions(sigma_fast_db=0.5, offsets="off", huber_k=None))
    assert _rmse(robust, net) < 0.8 * _rmse(plain, net)
    stat = robust.book._stats[bad]
    assert stat.weight < 0.2
    assert all(s.weight == 1.0 for s in plain.book._stats.values())
    # A new sample of the link is applied at its down-weighted variance.
    before = robust.book.variance(stat.count, stat.weight)
    assert before > 5.0 * robust.book.variance(stat.count)


def test_the_covariance_is_rebuilt_on_its_own_cadence_and_scaled_in_the_report() -> None:
    net = make_network(8, sigma_db=2.0, sigma_fast_db=1.0, polls=2, seed=23)
    opts = RecursiveOptions(sigma_fast_db=1.0, covariance_every=10_000, offsets="off")
    est = _bootstrapped(net, opts)
    est.relinearize(restart=False, covariance=True)
    P_before = est.covariance()
    x_before = est.x.copy()
    est.x = est.x + 0.3 * (est.x != 0.0)  # knock the mean off; only a relinearization brings it back
    est.relinearize(restart=False)  # not due: the mean is re-solved, the covariance kept
    np.testing.assert_array_equal(est.covariance(), P_before)
    np.testing.assert_allclose(est.x, x_before, atol=0.01)  # IRLS converges linearly: 1 cm
    est.update(net.samples[:6])  # new samples: the covariance moves on by the filter's updates
    est.relinearize(restart=False, covariance=True)
    assert not np.array_equal(est.covariance(), P_before)
    # The reported 2x2 blocks are the filter's times the variance factor (at least the F region's)
    # and the bootstrap's inflation with the F region of both factors' degrees of freedom.
    assert est.covariance_scale >= region_factor(45) > 1.0
    nodes = est.positions().by_id()
    k = est.index[5]
    assert est.node_scales()[k] >= est.covariance_scale
    np.testing.assert_allclose(
        np.array(nodes[5].cov), est.covariance()[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] * est.node_scales()[k]
    )
    # Large networks: the dense rebuild (O(n^3)) spaces out as n^2 / 125 reports.
    assert est._rebuild_every() == 10_000  # as asked
    default = RecursiveEstimator(net.calibration)
    for n, every in ((10, 20), (100, 200), (250, 500), (1000, 8000)):
        default.ids = list(range(n))
        assert default._rebuild_every() == every


def test_streamed_covariances_get_the_batch_reports_bootstrap_inflation() -> None:
    # 10 sensors, seeded: at every covariance rebuild the relinearized solve is resampled (the batch
    # report's residual bootstrap); each sensor's block gets its factor (>= 1) and the F region of
    # the residual factor's and the replicates' degrees of freedom. Without it: the plain factor.
    net = make_network(10, sigma_db=2.0, sigma_fast_db=1.0, polls=2, seed=103)
    on = RecursiveEstimator(net.calibration, options=RecursiveOptions(sigma_fast_db=1.0))
    off = RecursiveEstimator(net.calibration, options=RecursiveOptions(sigma_fast_db=1.0, bootstrap=False))
    for est in (on, off):
        for report in reports(net):
            est.update(report)
    np.testing.assert_allclose(off.node_scales(), off.covariance_scale)
    scales = on.node_scales()
    moved = ~on.fixed.reshape(-1, 2).all(axis=1)  # sensor 1 sits at the origin: nothing to resample
    assert np.all(scales[moved] > on.covariance_scale)  # the F region of fewer degrees of freedom
    assert on._inflation.max() > 1.2  # 2 dB over 3-10 m links: the curvature shows
    assert set(on._inflation_dof[moved].tolist()) <= {24.0, 48.0}  # replicates x rank (sensor 2: 1)
    nodes = on.positions().by_id()
    for node_id, k in on.index.items():
        block = on.covariance()[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] * scales[k]
        np.testing.assert_allclose(np.diag(np.array(nodes[node_id].cov)), np.diag(block))
    # Ellipses at least as wide as without the bootstrap, wider for the sensors that were resampled.
    plain = off.positions().by_id()
    wider = [
        np.trace(np.array(nodes[i].cov)) > np.trace(np.array(plain[i].cov)) for i in nodes if i in on.index
    ]
    assert sum(wider) >= 7


def test_region_factor_is_the_f_quantile_and_tends_to_one() -> None:
    assert region_factor(0) == 1.0
    assert region_factor(28) == pytest.approx(2.0 * 3.340386 / 5.991465, rel=1e-5)
    assert region_factor(10) > region_factor(28) > region_factor(1000) > 1.0
    assert region_factor(100_000) == pytest.approx(1.0, abs=1e-3)


def test_report_values_checks_and_drops_repeats_like_measurements() -> None:
    samples = [Sample(1, 2, -50.0, seq=0, round=1), Sample(1, 2, -50.0, seq=0, round=1), Sample(2, 1, -51.0)]
    assert report_values(samples, "dbm") == [(1, 2, -50.0), (2, 1, -51.0)]
    with pytest.raises(MeasurementError, match="cannot measure itself"):
        report_values([Sample(3, 3, -40.0)], "dbm")
    with pytest.raises(MeasurementError, match="battery_mv"):
        report_values([Sample(1, 2, 300.0, kind="adc")], "dbm")


def test_report_values_keep_one_link_measured_in_two_sweeps() -> None:
    # Same link, round and seq, measured in A's sweep and again in B's: two samples, as in the batch.
    samples = [Sample(5, 4, -60.0, seq=2, round=6, t=100.0), Sample(5, 4, -61.0, seq=2, round=6, t=130.0)]
    assert report_values(samples, "dbm") == [(5, 4, -60.0), (5, 4, -61.0)]


def test_made_up_start_priors_do_not_bend_the_relinearized_layout() -> None:
    # Admissions place sensors by sequential multilateration; their broad start priors are centred
    # there. A relinearization must follow the links, not a thousand weak springs to those places
    # (at full strength, 25 m displaced priors moved this layout by over a metre).
    net = make_network(60, degree=10.0, sigma_db=1.0, seed=24)
    truth = _framed_truth(net)
    opts = RecursiveOptions(sigma_fast_db=0.0, offsets="off", huber_k=None)
    layouts = []
    for shift in (0.0, 25.0):
        est = RecursiveEstimator.from_start(net.calibration, truth, sigma_m=30.0, fixed=FIXED, options=opts)
        for s in net.samples:
            est.book.add(est.book.key(s.tx, s.rx), s.rssi, s.tx, s.rx)
        rng = np.random.default_rng(25)
        est.prior_mean = est.prior_mean + np.where(est.fixed, 0.0, rng.normal(0.0, shift, est.x.shape[0]))
        est.relinearize(restart=False, covariance=True)
        layouts.append(est.x.copy())
    assert float(np.abs(layouts[1] - layouts[0]).max()) < 0.05


def test_separate_directions_tell_a_hot_transmitter_from_a_hot_receiver() -> None:
    net = make_network(15, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=21)
    hot_tx = [replace(s, rssi=s.rssi + (6.0 if s.tx == 5 else 0.0)) for s in net.samples]
    est = _streamed(net, hot_tx, RecursiveOptions(sigma_fast_db=0.5, link_mode="separate"))
    assert est.use_offsets
    k = est.index[5]
    assert abs(est.tx_offset[k] - 6.0) < 1.0
    assert abs(est.rx_offset[k]) < 1.0
    others = np.delete(np.arange(len(est.ids)), k)
    assert float(np.abs(est.tx_offset[others]).max()) < 1.5
    assert float(np.abs(est.rx_offset[others]).max()) < 1.5


def _streamed_layout(
    positions: dict[int, tuple[float, float]], seed: int, sigma_db: float = 3.0
) -> Positions:
    net = make_network(len(positions), positions=positions, sigma_db=sigma_db, polls=2, seed=seed)
    est = RecursiveEstimator(net.calibration)
    for report in reports(net):
        est.update(report)
    est.relinearize(restart=False, covariance=True)  # settled on every report
    return est.positions()


def test_an_uncertain_reflection_gives_every_streamed_node_its_mirror_place() -> None:
    # Sensor 3 a few centimetres off the line through 1 and 2: the frame's reflection is a coin
    # toss, so each node off the axis is also reported at (x, -y), flagged flip_ambiguous.
    layout = {1: (0.0, 0.0), 2: (6.0, 0.0), 3: (3.0, 0.05), 4: (1.0, 5.0), 5: (5.0, -4.0), 6: (2.0, -6.0)}
    pos = _streamed_layout(layout, seed=3)
    assert pos.info["reflection_p"] > 0.01
    for node in pos.nodes:
        if not node.localizable or node.y == 0.0:
            continue
        assert node.mirror is not None
        assert "flip_ambiguous" in node.flags
        assert (node.mirror.x, node.mirror.y) == (node.x, -node.y)
        assert node.reflection_p == pos.info["reflection_p"]
        assert node.mirror.cov[0][1] == -node.cov[0][1]


def test_a_certain_reflection_leaves_the_streamed_ellipses_alone() -> None:
    layout = {1: (0.0, 0.0), 2: (6.0, 0.0), 3: (3.0, 6.0), 4: (1.0, 3.0), 5: (5.0, 4.0), 6: (7.0, 7.0)}
    pos = _streamed_layout(layout, seed=3, sigma_db=1.0)
    assert pos.info["reflection_p"] <= 0.01
    node3 = next(n for n in pos.nodes if n.id == 3)
    assert node3.cov[1][1] < (2.0 * node3.y) ** 2 / 5.99  # the mirror would lie outside
    assert all(n.mirror is None and "flip_ambiguous" not in n.flags for n in pos.nodes)
