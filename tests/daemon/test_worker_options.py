"""The daemon's settings reach the recursive estimator as they reach the batch solve."""

from __future__ import annotations

from snapd.config import EstimatorSettings
from snapd.daemon.worker import locate_options, recursive_options
from snapd.estimator.model import HUBER_K


def test_the_recursive_estimator_gets_the_batch_solves_loss_and_offsets_policy() -> None:
    default = recursive_options(EstimatorSettings())
    batch = locate_options(EstimatorSettings())
    assert (default.huber_k, default.offsets) == (HUBER_K, "auto") == (batch.huber_k, batch.offsets)
    plain = recursive_options(EstimatorSettings(loss="linear", node_offsets=False, bidirectional="separate"))
    assert (plain.huber_k, plain.offsets, plain.link_mode) == (None, "off", "separate")
    assert recursive_options(EstimatorSettings(bidirectional="pool")).link_mode == "merge"
