"""What a relinearization does to the streamed positions on partial data (docs/benchmarks.md,
"Relinearizing a partial stream"): it solves the link means alone, like the batch solve, and a
sensor the links do not fix is served as such."""

from __future__ import annotations

import numpy as np

from benchmarks.synthetic import make_network, reports
from snapd.estimator import RecursiveEstimator, RecursiveOptions
from snapd.estimator.recursive.report import streaming_positions


def test_a_streamed_sensor_the_links_do_not_fix_is_not_rigid() -> None:
    """A sensor whose variance is beyond (100 x the network's extent)² (one the relinearization let
    run off, ``snapd sim hall``) is served ``not_rigid``, not localizable; the others are not."""
    net = make_network(12, sigma_db=1.0, sigma_fast_db=0.5, polls=2, seed=31)
    est = RecursiveEstimator(net.calibration, options=RecursiveOptions(sigma_fast_db=0.5))
    for report in reports(net):
        est.update(report)
    assert est.P is not None
    blocks = est.P.node_blocks() * est.covariance_scale
    assert all(n.localizable for n in est.positions().nodes)
    k = est.index[7]
    x = est.x.copy()
    x[2 * k : 2 * k + 2] = (-700.0, -600.0)  # far outside the 17 m network, as in the hall
    blocks[k] = np.diag([3e4, 3.5e4]) ** 2
    served = streaming_positions(
        est.book, est.index, x, blocks, frame_ids=est.frame_ids, absolute=False, moving=(), info={}
    ).by_id()
    assert not served[7].localizable
    assert "not_rigid" in served[7].flags
    assert served[7].mirror is None
    assert all(n.localizable and not n.flags for i, n in served.items() if i != 7)
