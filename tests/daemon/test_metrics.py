"""The daemon's collector: every counter a part keeps is exposed, under a Prometheus name."""

from __future__ import annotations

import pytest

from snapd.daemon.metrics import LINK_COUNTERS, RELAY_COUNTERS, ROUND_COUNTERS, histogram
from snapd.daemon.worker import Timing
from snapd.rounds.engine import Rotation
from snapd.wire.link import SerialLink
from snapd.wire.relay import RelayClient
from snapd.wire.transport import Connection


async def _never() -> Connection:
    raise OSError("not opened in this test")


def test_every_counter_of_the_link_relay_and_round_engine_has_a_metric() -> None:
    link = SerialLink(_never)
    relay = RelayClient(link)
    rotation = Rotation(relay, link)
    # A counter added to a part without a line in the tables would vanish from /metrics.
    assert set(link.counters()) == set(LINK_COUNTERS)
    assert set(relay.counters()) - set(link.counters()) == set(RELAY_COUNTERS)
    assert set(rotation.counters) == set(ROUND_COUNTERS)
    for spec in (*LINK_COUNTERS.values(), *RELAY_COUNTERS.values(), *ROUND_COUNTERS.values()):
        if spec is not None:
            assert not spec.name.endswith("_total"), spec.name  # the library adds it
            assert spec.help.endswith("."), spec.name  # a sentence for a person, not a class path
            assert "snapd." not in spec.help, spec.name


def test_a_timing_is_a_cumulative_histogram() -> None:
    timing = Timing((0.1, 1.0))
    for seconds in (0.05, 0.1, 0.5, 3.0):
        timing.add(seconds)
    family = histogram("estimator_solve_duration", "Solve times.", timing)
    samples = {(s.name, s.labels.get("le")): s.value for s in family.samples}
    assert samples[("snapd_estimator_solve_duration_seconds_bucket", "0.1")] == 2  # 0.1 is at most 0.1
    assert samples[("snapd_estimator_solve_duration_seconds_bucket", "1.0")] == 3
    assert samples[("snapd_estimator_solve_duration_seconds_bucket", "+Inf")] == 4
    assert samples[("snapd_estimator_solve_duration_seconds_count", None)] == 4
    assert samples[("snapd_estimator_solve_duration_seconds_sum", None)] == pytest.approx(3.65)
    with pytest.raises(ValueError, match="must increase"):
        Timing((1.0, 0.5))
