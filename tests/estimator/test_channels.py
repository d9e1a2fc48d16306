"""Links over several radio channels: reduced per channel, power-averaged, and a static sigma
that follows the number of channels (docs/estimation.md, "Channels")."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from snapd.domain import Sample
from snapd.estimator import (
    Calibration,
    ChannelCalibration,
    LocateOptions,
    Measurements,
    RecursiveEstimator,
    RecursiveOptions,
    fit_calibration,
    locate,
)
from snapd.estimator.batch.solver import rss_sigma
from snapd.estimator.bidirectional import links_for
from snapd.estimator.coordinates import procrustes
from snapd.estimator.model import CHANNEL_SHARED, group_links
from snapd.estimator.recursive.links import LinkBook, channel_factor


def test_a_link_is_the_power_mean_of_its_channels_means_each_channel_weighing_the_same() -> None:
    # link 1->2: channel 11 read -50 three times, channel 12 read -60 once
    samples = [Sample(1, 2, -50.0, seq=k, round=1, t=float(k), channel=11) for k in range(3)]
    samples.append(Sample(1, 2, -60.0, seq=0, round=1, t=9.0, channel=12))
    samples.append(Sample(2, 1, -55.0, seq=0, round=1, t=9.0, channel=12))
    m = Measurements.from_samples(samples)
    assert m.channel is not None
    links = links_for(m, "separate")
    by = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(links.tx, links.rx, strict=True))}
    one_two = by[(0, 1)]
    power = 10 * math.log10((10**-5.0 + 10**-6.0) / 2)  # -52.60 dB: -50 and -60 dBm in mW
    assert links.mean[one_two] == pytest.approx(power)  # not the mean of the four samples
    assert links.count[one_two] == 4
    assert list(links.channel_count()) == [2 if k == one_two else 1 for k in range(links.size)]
    averaged = links_for(m, "average")
    assert averaged.size == 1
    assert averaged.mean[0] == pytest.approx((power + -55.0) / 2)
    assert averaged.channel_count()[0] == 2


def test_without_channels_nothing_changes() -> None:
    samples = [Sample(1, 2, -50.0 - k, seq=k, round=1, t=float(k)) for k in range(4)]
    same_channel = [Sample(s.tx, s.rx, s.rssi, seq=s.seq, round=1, t=s.t, channel=26) for s in samples]
    for group in (samples, same_channel):
        m = Measurements.from_samples(group)
        assert m.channel is None  # one channel is the single-channel case
        links = links_for(m, "separate")
        assert links.mean[0] == pytest.approx(-51.5)
        assert links.channels is None


def test_the_static_sigma_follows_the_number_of_channels() -> None:
    rng = np.random.default_rng(1)
    tx = np.zeros(16, dtype=np.intp)
    rx = np.ones(16, dtype=np.intp)
    rssi = rng.normal(-60.0, 1.0, 16)
    one = group_links(2, tx, rx, rssi)
    eight = group_links(2, tx, rx, rssi, channel=np.repeat(np.arange(11, 19), 2))
    s1 = rss_sigma(one, 7.0)[0]
    s8 = rss_sigma(eight, 7.0)[0]
    fast1 = one.pooled_fast_variance() / 16
    fast8 = eight.pooled_fast_variance() / 16
    assert s1**2 == pytest.approx(49.0 + fast1)
    assert s8**2 == pytest.approx(49.0 * (CHANNEL_SHARED + (1 - CHANNEL_SHARED) / 8) + fast8)
    assert pytest.approx(0.627, abs=1e-3) == CHANNEL_SHARED


def test_the_recursive_estimator_takes_a_sample_of_a_new_channel_as_new() -> None:
    from snapd.estimator.recursive.links import report_values

    on_11 = Sample(2, 1, -50.0, round=1, seq=0, t=1.0, active=1, channel=11)
    on_12 = Sample(2, 1, -57.0, round=1, seq=0, t=1.0, active=1, channel=12)
    assert [v for _, _, v in report_values([on_11, on_12, on_11], "dbm")] == [-50.0, -57.0]


def _channel_network(
    rng: np.random.Generator, offsets: dict[int, float], *, n: int = 12, keep: float = 1.0
) -> tuple[dict[int, tuple[float, float]], list[Sample]]:
    """All pairs of ``n`` sensors on every channel of ``offsets`` (that many dB above the line):
    4 dB shared shadowing per link, 3 dB per (link, channel), 1 dB fast fading, two polls; with
    ``keep`` < 1 each (link, channel) is measured with that probability only."""
    pos = {i + 1: (float(x), float(y)) for i, (x, y) in enumerate(rng.uniform(0.0, 20.0, (n, 2)))}
    samples: list[Sample] = []
    for i in pos:
        for j in pos:
            if i == j:
                continue
            line = -25.0 * math.log10(math.dist(pos[i], pos[j])) - 45.0 + rng.normal(0.0, 4.0)
            for ch, off in offsets.items():
                part = rng.normal(0.0, 3.0)
                if rng.random() >= keep:
                    continue
                for seq in range(2):
                    rssi = line + off + part + rng.normal(0.0, 1.0)
                    samples.append(Sample(i, j, rssi, seq=seq, round=1, t=float(seq), channel=ch))
    return pos, samples


def test_a_channel_offset_is_taken_out_of_each_channel_before_the_channels_are_combined() -> None:
    samples = [
        Sample(1, 2, -50.0, seq=0, round=1, t=0.0, channel=11),
        Sample(1, 2, -54.0, seq=0, round=1, t=0.0, channel=12),
        Sample(1, 2, -60.0, seq=0, round=1, t=0.0, channel=13),  # no entry: taken as read
    ]
    cal = Calibration(c=-40.0, channels={11: ChannelCalibration(c=-38.0), 12: ChannelCalibration(c=-44.0)})
    assert cal.channel_offset(11) == 2.0
    assert cal.channel_offset(13) == 0.0
    assert cal.channel_offset(None) == 0.0
    m = Measurements.from_samples(samples, cal)
    assert list(m.rssi) == [-52.0, -50.0, -60.0]
    links = links_for(m, "separate")
    power = 10 * math.log10((10**-5.2 + 10**-5.0 + 10**-6.0) / 3)
    assert links.mean[0] == pytest.approx(power)
    # One channel alone is moved too: the entry says how that channel reads.
    alone = Measurements.from_samples(samples[1:2], cal)
    assert alone.channel is None
    assert list(alone.rssi) == [-50.0]


def test_calibrate_fits_each_channels_offset_and_the_single_channel_sigma() -> None:
    offsets = {11: -3.0, 12: 0.0, 13: 2.0, 14: 5.0}
    pos, samples = _channel_network(np.random.default_rng(5), offsets)
    fit = fit_calibration(samples, pos)
    cal = fit.calibration
    assert sorted(cal.channels) == [11, 12, 13, 14]
    assert fit.channels is not None
    got = fit.channels.offset_db
    assert sum(got.values()) == pytest.approx(0.0, abs=1e-6)  # the gauge: they average to 0
    for ch, off in offsets.items():  # 132 links: each offset to about 0.3 dB
        assert got[ch] - got[11] == pytest.approx(off - offsets[11], abs=1.2)
        assert cal.channel_offset(ch) - cal.channel_offset(11) == pytest.approx(got[ch] - got[11])
    assert fit.channels.mean_channels == 4.0
    # sigma_db is one channel's spread (4 dB shared, 3 per channel, 1/sqrt(2) fast): 5.05 dB
    assert cal.sigma_db == pytest.approx(math.sqrt(16 + 9 + 0.5), rel=0.12)
    assert fit.channels.sigma_links_db < cal.sigma_db
    assert cal.a == pytest.approx(-25.0, abs=2.5)
    assert "4 channel(s)" in fit.summary()
    # Taken out again by the estimator, the channels read as the one line: the links' combined
    # means of the corrected data average where the uncorrected ones did.
    meas = Measurements.from_samples(samples, cal)
    plain = Measurements.from_samples(samples, replace(cal, channels={}))
    corrected = links_for(meas, "separate").mean
    raw = links_for(plain, "separate").mean
    assert float(np.mean(corrected)) == pytest.approx(float(np.mean(raw)), abs=0.05)


def test_channel_offsets_matter_when_links_were_measured_on_different_channels() -> None:
    # Each (link, channel) measured with probability 0.3: a link's channels are a lottery, and
    # without the offsets its mean carries whichever channels it drew.
    offsets = {11: -6.0, 12: -2.0, 13: 2.0, 14: 6.0}
    pos, samples = _channel_network(np.random.default_rng(8), offsets, n=16, keep=0.3)
    cal = fit_calibration(samples, pos).calibration
    truth = np.array([pos[i] for i in sorted(pos)])

    def rmse(c: Calibration) -> float:
        got = locate(samples, c).by_id()
        est = np.array([(got[i].x, got[i].y) for i in sorted(pos)])
        aligned = procrustes(est, truth).apply(est)
        return float(np.sqrt(((aligned - truth) ** 2).sum(axis=1).mean()))

    with_offsets, without = rmse(cal), rmse(replace(cal, channels={}))
    assert with_offsets < 0.85 * without, (with_offsets, without)


def test_a_channel_measured_on_too_few_links_gets_no_offset() -> None:
    pos, samples = _channel_network(np.random.default_rng(2), {11: 0.0, 12: 3.0}, n=6)
    first = samples[0]  # one link once on channel 20 too
    stray = [Sample(first.tx, first.rx, first.rssi, seq=0, round=2, t=0.0, channel=20)]
    fit = fit_calibration(samples + stray, pos)
    assert sorted(fit.calibration.channels) == [11, 12]
    assert fit.channels is not None
    assert fit.channels.skipped == (20,)
    assert "channel(s) 20: too few links" in fit.summary()


def test_the_recursive_book_reduces_per_channel_and_lowers_the_static_floor_with_k() -> None:
    book = LinkBook(Calibration(), symmetric=True, static_var=49.0, fast_var=1.0)
    for value, channel in ((-50.0, 11), (-52.0, 11), (-60.0, 12)):
        book.add((1, 2), value, 1, 2, channel)
    keys, means, var = book.static_links({1: 0, 2: 1}, mark=False)
    assert keys == [(1, 2)]
    assert means[0] == pytest.approx(10 * math.log10((10**-5.1 + 10**-6.0) / 2))  # -51 and -60 dB
    assert var[0] == pytest.approx(49.0 * (CHANNEL_SHARED + (1 - CHANNEL_SHARED) / 2) + 1.0 / 3)
    assert channel_factor(1) == 1.0
    # Without labels (or one label) nothing changes: the plain running mean at the full floor.
    plain = LinkBook(Calibration(), symmetric=True, static_var=49.0, fast_var=1.0)
    for value in (-50.0, -52.0, -60.0):
        plain.add((1, 2), value, 1, 2)
    _, plain_means, plain_var = plain.static_links({1: 0, 2: 1}, mark=False)
    assert (plain_means[0], plain_var[0]) == (pytest.approx(-54.0), pytest.approx(49.0 + 1.0 / 3))


def test_a_new_channel_is_an_increment_that_the_filter_takes_at_the_lower_floor() -> None:
    book = LinkBook(Calibration(), symmetric=True, static_var=49.0, fast_var=1.0)
    book.add((1, 2), -50.0, 1, 2, 11)
    first = book.increment((1, 2))
    book.add((1, 2), -60.0, 1, 2, 12)
    second = book.increment((1, 2))
    assert first is not None
    assert second is not None
    # Summed, the increments are one measurement of the power mean at the two-channel variance.
    w = 1 / first[1] + 1 / second[1]
    assert 1 / w == pytest.approx(49.0 * (CHANNEL_SHARED + (1 - CHANNEL_SHARED) / 2) + 1.0 / 2)
    assert (first[0] / first[1] + second[0] / second[1]) / w == pytest.approx(
        10 * math.log10((10**-5.0 + 10**-6.0) / 2)
    )


def test_streaming_and_batch_take_the_channels_alike() -> None:
    # The same multi-channel samples, reports per (channel, active sensor) as the daemon's rounds
    # give them, with channel offsets in the calibration: the recursive estimator's link means
    # are the batch's, and its positions end near the batch's.
    offsets = {11: -4.0, 12: 0.0, 13: 4.0}
    pos, samples = _channel_network(np.random.default_rng(21), offsets, n=9)
    cal = fit_calibration(samples, pos).calibration
    est = RecursiveEstimator(cal, options=RecursiveOptions(link_mode="merge"))
    for channel in offsets:
        for active in sorted(pos):
            report = [s for s in samples if s.channel == channel and s.tx == active]
            est.update(report)
    meas = Measurements.from_samples(samples, cal)
    links = links_for(meas, "merge")
    batch_means = {
        (int(meas.node_ids[a]), int(meas.node_ids[b])): float(m)
        for a, b, m in zip(links.tx, links.rx, links.mean, strict=True)
    }
    keys, means, _ = est.book.static_links({i: i for i in pos}, mark=False)
    assert len(keys) == len(batch_means) == 36
    for key, mean in zip(keys, means.tolist(), strict=True):
        assert mean == pytest.approx(batch_means[key], abs=1e-9)
    assert set(links.channel_count().tolist()) == {3}
    streamed = est.positions().by_id()
    batch = locate(meas, cal, options=LocateOptions(bidirectional="merge")).by_id()
    a = np.array([(streamed[i].x, streamed[i].y) for i in sorted(pos)])
    b = np.array([(batch[i].x, batch[i].y) for i in sorted(pos)])
    gap = float(np.sqrt(((procrustes(a, b).apply(a) - b) ** 2).sum(axis=1).mean()))
    assert gap < 1.0, gap
