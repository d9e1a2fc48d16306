"""Links over several radio channels: reduced per channel, power-averaged, and a static sigma
that follows the number of channels (docs/estimation.md, "Channels")."""

from __future__ import annotations

import math

import numpy as np
import pytest

from snapd.domain import Sample
from snapd.estimator import Measurements
from snapd.estimator.batch.solver import rss_sigma
from snapd.estimator.bidirectional import links_for
from snapd.estimator.model import CHANNEL_SHARED, group_links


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
