"""Reference frames: the paper's relative frame, rigid alignment, and moving covariances with them.

A rigid map is ``p' = p @ R.T + t`` with ``R`` orthogonal (a reflection has det R = -1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from snapd.estimator.model import FloatArray, IntArray


@dataclass(frozen=True, slots=True)
class RigidMap:
    """``p' = p @ R.T + t``; R orthogonal, 2x2."""

    R: FloatArray
    t: FloatArray

    def apply(self, positions: FloatArray) -> FloatArray:
        return np.asarray(positions @ self.R.T + self.t, dtype=np.float64)

    def apply_cov(self, cov: FloatArray) -> FloatArray:
        """(..., 2, 2) covariances into the new frame: ``R C R'``."""
        return np.asarray(self.R @ cov @ self.R.T, dtype=np.float64)

    def information(self, info: sp.spmatrix, n_nodes: int) -> sp.csr_matrix:
        """A position information matrix (first 2n coordinates, node-interleaved) into the new frame.

        ``F' = B F B'`` with ``B = blockdiag(R)`` on the positions and identity elsewhere.
        """
        size = info.shape[0]
        blocks = sp.block_diag([self.R] * n_nodes, format="csr")
        if size > 2 * n_nodes:
            blocks = sp.block_diag([blocks, sp.identity(size - 2 * n_nodes)], format="csr")
        return sp.csr_matrix(blocks @ info @ blocks.T)


def axis_frame(positions: FloatArray, first: int, second: int) -> RigidMap:
    """The rotation and shift putting ``first`` at the origin and ``second`` on +x (no
    reflection: a layout's handedness is kept)."""
    p1 = positions[first]
    v = positions[second] - p1
    norm = float(np.hypot(v[0], v[1]))
    ex = v / norm if norm > 0 else np.array([1.0, 0.0])
    R = np.array([[ex[0], ex[1]], [-ex[1], ex[0]]])
    return RigidMap(R=R, t=-(R @ p1))


def relative_frame(positions: FloatArray, first: int, second: int, third: int | None) -> RigidMap:
    """The paper's frame: ``first`` at the origin, ``second`` on +x, ``third`` at y > 0."""
    axes = axis_frame(positions, first, second)
    p1 = positions[first]
    p3 = positions[third] if third is not None else p1 + np.array([0.0, 1.0])
    if float((axes.R @ (p3 - p1))[1]) < 0.0:
        R = np.diag([1.0, -1.0]) @ axes.R
        return RigidMap(R=R, t=-(R @ p1))
    return axes


def procrustes(source: FloatArray, target: FloatArray, *, reflection: bool = True) -> RigidMap:
    """Best rigid map (least squares, no scaling) taking ``source`` points onto ``target``."""
    ms, mt = source.mean(axis=0), target.mean(axis=0)
    H = (source - ms).T @ (target - mt)
    U, _, Vt = np.linalg.svd(H)
    R = (U @ Vt).T
    if not reflection and np.linalg.det(R) < 0.0:
        U[:, -1] *= -1.0
        R = (U @ Vt).T
    return RigidMap(R=R, t=mt - ms @ R.T)


def aligned_rmse(estimate: FloatArray, truth: FloatArray, *, reflection: bool = True) -> float:
    """RMS position error after the best rigid alignment (with reflection by default)."""
    m = procrustes(estimate, truth, reflection=reflection)
    err = m.apply(estimate) - truth
    return float(np.sqrt((err * err).sum(axis=1).mean()))


def frame_nodes(node_ids: IntArray | np.ndarray, degree: np.ndarray) -> tuple[int, int, int | None]:
    """Indices of the paper's sensors 1, 2, 3: the three lowest ids that have links.

    With only two such sensors the third is None (no reflection to fix); with fewer, ValueError.
    """
    order = [int(k) for k in np.argsort(node_ids) if degree[k] > 0]
    if len(order) < 2:
        raise ValueError("the relative frame needs two sensors with links")
    return order[0], order[1], order[2] if len(order) > 2 else None
