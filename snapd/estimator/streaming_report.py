"""The recursive estimator's state as the core's ``Positions`` (stage "streaming").

Localized sensors: their state and 2x2 covariance block, in the relative frame (reflected when the
third frame sensor has drifted to y < 0) or the anchors' absolute frame. Sensors seen but not yet
localized: at the centroid of their localized neighbours with a covariance the size of the network,
``localizable: false`` and ``too_few_links``. Sensors declared moving carry the flag ``moving``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from snapd.estimator.results import Ellipse, NodePosition, Positions
from snapd.estimator.uncertainty import REFLECTION_P, cover_mirror, ellipse, reflection_probability

if TYPE_CHECKING:
    from snapd.estimator.streaming import RecursiveEstimator


def streaming_positions(est: RecursiveEstimator) -> Positions:
    """The current estimate as the core's ``Positions`` (stage "streaming")."""
    nodes: list[NodePosition] = []
    pos = est.x.reshape(-1, 2).copy()
    # The relative frame's third sensor: its y's sign fixes the reflection.
    third = (
        est.index[est.frame_ids[2]]
        if not est.absolute and len(est.frame_ids) == 3 and est.frame_ids[2] in est.index
        else None
    )
    flip = -1.0 if third is not None and pos[third, 1] < 0.0 else 1.0
    # Only the 2x2 blocks: a full copy of P per report would cost O(n^2) memory traffic each time.
    blocks = est.P.node_blocks() if est.P is not None else np.zeros((0, 2, 2))
    # The residual variance factor of the last relinearization (never below 1): heavier residuals
    # than the calibration's sigma widen the ellipses, as in the batch report.
    blocks = blocks * est.covariance_scale
    span = float(np.ptp(pos, axis=0).max()) if pos.shape[0] > 1 else 10.0
    # The relative frame's reflection rests on the sign of the third frame sensor's y: when the
    # data leave it uncertain, every ellipse also holds the node's mirror image (as in the batch
    # report; uncertainty.cover_mirror).
    p_mirror = 0.0
    if third is not None:
        p_mirror = reflection_probability(float(pos[third, 1]), float(blocks[third, 1, 1]))
    mirror = p_mirror > REFLECTION_P
    for node_id in sorted(est.book.nodes):
        links = len(est.book.neighbours(node_id))
        if node_id in est.index:
            k = est.index[node_id]
            cov = blocks[k].copy()
            cov[0, 1] *= flip
            cov[1, 0] *= flip
            xy = (float(pos[k, 0]), float(pos[k, 1] * flip))
            if mirror:
                cov = cover_mirror(np.array([xy]), cov[None])[0]
            flags: tuple[str, ...] = ("moving",) if node_id in est.moving else ()
            localizable = True
        else:
            peers = [p for p in est.book.neighbours(node_id) if p in est.index]
            centre = pos[[est.index[p] for p in peers]].mean(axis=0) if peers else np.zeros(2)
            xy = (float(centre[0]), float(centre[1] * flip))
            cov = np.eye(2) * max(span, 1.0) ** 2
            flags, localizable = ("too_few_links",), False
        major, minor, angle = ellipse(cov)
        nodes.append(
            NodePosition(
                id=node_id,
                x=xy[0],
                y=xy[1],
                cov=((float(cov[0, 0]), float(cov[0, 1])), (float(cov[1, 0]), float(cov[1, 1]))),
                localizable=localizable,
                flags=flags,
                ellipse=Ellipse(major, minor, angle),
                links=links,
            )
        )
    info = {
        "method": "recursive",
        "reports": est.reports,
        "relinearizations": est.relinearizations,
        "frame_nodes": list(est.frame_ids),
        "localized": len(est.ids),
        "covariance_scale": est.covariance_scale,
        "reflection_p": p_mirror,
        "offsets": est.use_offsets,
    }
    return Positions(
        frame="absolute" if est.absolute else "relative",
        nodes=tuple(nodes),
        stage="streaming",
        info=info,
    )
