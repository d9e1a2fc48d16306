"""The recursive estimator's state as the core's ``Positions`` (stage "streaming").

Localized sensors: their state and 2x2 covariance block, in the relative frame (reflected when the
third frame sensor has drifted to y < 0) or the anchors' absolute frame. Sensors seen but not yet
localized: at the centroid of their localized neighbours with a covariance the size of the network,
``localizable: false`` and ``too_few_links``. Sensors declared moving carry the flag ``moving``.

A localized sensor whose variance exceeds (100 x the extent of the bulk of the network)² is one the
links do not fix (as in the batch report: ``not_rigid``, not localizable): a sensor admitted with
three links that disagree (walls) has a log-flat cost under Huber's loss, and a relinearization,
which weakens the made-up start priors 10⁴ times, lets it run off by a kilometre (``snapd sim
hall``, docs/benchmarks.md). The extent is the 5-95 % range of the positions, so that the runaway
itself does not stretch it.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from snapd.domain import NodeFlag
from snapd.estimator.model import FloatArray
from snapd.estimator.recursive.links import LinkBook
from snapd.estimator.results import Ellipse, NodePosition, Positions
from snapd.estimator.uncertainty import REFLECTION_P, ellipses, mirror_place, reflection_probability

# A localized sensor's covariance trace beyond this times the bulk's extent² is a position the links
# do not fix (the batch report's rule, ``batch.report``).
UNFIXED_VARIANCE_RATIO = 1e4


def bulk_extent(pos: FloatArray) -> float:
    """The larger side of the 5-95 % range of the positions (m, at least 1): the network's extent
    without a few sensors far outside it."""
    if pos.shape[0] < 2:
        return 1.0
    lo, hi = np.percentile(pos, [5.0, 95.0], axis=0)
    return max(float((hi - lo).max()), 1.0)


def streaming_positions(
    book: LinkBook,
    index: Mapping[int, int],
    x: FloatArray,
    blocks: FloatArray,
    *,
    frame_ids: tuple[int, ...],
    absolute: bool,
    moving: Collection[int],
    info: Mapping[str, Any],
) -> Positions:
    """The filter's state as the core's ``Positions`` (stage "streaming").

    ``book`` holds every sensor seen and its links; ``index`` maps the localized ones to their
    place in the state ``x`` (2n,); ``blocks`` (n, 2, 2) are their covariances, already scaled by
    the residual variance factor. ``frame_ids`` are the relative frame's sensors, ``absolute``
    says the frame is the anchors'. ``info`` goes into the result's info with ``reflection_p``.
    """
    nodes: list[NodePosition] = []
    pos = x.reshape(-1, 2).copy()
    # The relative frame's third sensor: its y's sign fixes the reflection.
    third = index[frame_ids[2]] if not absolute and len(frame_ids) == 3 and frame_ids[2] in index else None
    flip = -1.0 if third is not None and pos[third, 1] < 0.0 else 1.0
    span = float(np.ptp(pos, axis=0).max()) if pos.shape[0] > 1 else 10.0
    # The relative frame's reflection rests on the sign of the third frame sensor's y: when the
    # data leave it uncertain, every node is also reported at its mirror image with that
    # probability (as in the batch report; uncertainty.mirror_place).
    p_mirror = 0.0
    if third is not None:
        p_mirror = reflection_probability(float(pos[third, 1]), float(blocks[third, 1, 1]))
    mirror = p_mirror > REFLECTION_P
    unfixed = UNFIXED_VARIANCE_RATIO * bulk_extent(pos) ** 2
    # Every sensor's reported covariance first, then their ellipses in one stacked ``eigh``
    # (``uncertainty.ellipses``: the same numbers as ``ellipse`` per node) and the rigidity test
    # on the whole stack: one numpy call per sensor costs more than the arithmetic (1000 sensors:
    # 10 ms a call per node, docs/benchmarks.md, issue 12 item 8 session 8).
    ids = sorted(book.nodes)
    covs = np.empty((len(ids), 2, 2))
    centres: dict[int, FloatArray] = {}
    for row, node_id in enumerate(ids):
        if node_id in index:
            covs[row] = blocks[index[node_id]]
        else:
            peers = [p for p in book.neighbours(node_id) if p in index]
            centres[node_id] = pos[[index[p] for p in peers]].mean(axis=0) if peers else np.zeros(2)
            covs[row] = np.eye(2) * max(span, 1.0) ** 2
    located = np.array([node_id in index for node_id in ids], dtype=bool)
    covs[located, 0, 1] *= flip
    covs[located, 1, 0] *= flip
    # np.trace of a 2x2 block is its two diagonal entries' sum; all four entries finite.
    rigid = (np.isfinite(covs).all(axis=(1, 2)) & ~(covs[:, 0, 0] + covs[:, 1, 1] > unfixed)).tolist()
    majors, minors, angles = (a.tolist() for a in ellipses(covs))
    cov_values = covs.tolist()
    for row, node_id in enumerate(ids):
        links = len(book.neighbours(node_id))
        cov = covs[row]
        if node_id in index:
            k = index[node_id]
            xy = (float(pos[k, 0]), float(pos[k, 1] * flip))
            second = mirror_place(xy[0], xy[1], cov, p_mirror) if mirror else None
            flags: tuple[NodeFlag, ...] = (NodeFlag.MOVING,) if node_id in moving else ()
            if not rigid[row]:
                flags += (NodeFlag.NOT_RIGID,)
                second = None
            elif second is not None:
                flags += (NodeFlag.FLIP_AMBIGUOUS,)
            localizable = NodeFlag.NOT_RIGID not in flags  # flip_ambiguous stays localizable
        else:
            centre = centres[node_id]
            xy = (float(centre[0]), float(centre[1] * flip))
            flags, localizable = (NodeFlag.TOO_FEW_LINKS,), False
            second = None
        (c00, c01), (c10, c11) = cov_values[row]
        nodes.append(
            NodePosition(
                id=node_id,
                x=xy[0],
                y=xy[1],
                cov=((c00, c01), (c10, c11)),
                localizable=localizable,
                flags=flags,
                ellipse=Ellipse(majors[row], minors[row], angles[row]),
                links=links,
                mirror=second,
            )
        )
    return Positions(
        frame="absolute" if absolute else "relative",
        nodes=tuple(nodes),
        stage="streaming",
        info={**info, "reflection_p": p_mirror},
    )
