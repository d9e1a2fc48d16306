"""Starts: the paper's trilateration by hand (eq. 2-3 and the d3k test), MDS, MDS-MAP, SMACOF."""

from __future__ import annotations

import math

import numpy as np
import pytest

from snapd.estimator.coordinates import aligned_rmse
from snapd.estimator.starts import PairRanges, classical_mds, mds_map, smacof, trilateration


def _ranges(points: np.ndarray, pairs: list[tuple[int, int]] | None = None) -> PairRanges:
    n = points.shape[0]
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    i = np.array([p[0] for p in pairs], dtype=np.intp)
    j = np.array([p[1] for p in pairs], dtype=np.intp)
    return PairRanges(n, i, j, np.hypot(*(points[i] - points[j]).T))


def _by_hand(d12: float, d13: float, d23: float) -> tuple[float, float]:
    x = (d13**2 - d23**2 + d12**2) / (2 * d12)  # eq. 2
    return x, math.sqrt(d13**2 - x**2)  # eq. 3, the positive root


def test_the_papers_worked_example_sensors_3_and_4() -> None:
    # Sensor 1 at (0, 0), sensor 2 at (d12, 0) = (4, 0). Sensor 3: d13 = 3, d23 = 5.
    # By hand: x3 = (9 - 25 + 16) / 8 = 0, y3 = sqrt(9 - 0) = 3.
    assert _by_hand(4.0, 3.0, 5.0) == (0.0, 3.0)
    # Sensor 4: d14 = 5, d24 = 3: x4 = (25 - 9 + 16) / 8 = 4, y4 = +-sqrt(25 - 16) = +-3.
    # d34 = 4 matches (4, 3) (its distance to sensor 3 is 4), not (4, -3) (sqrt(52) = 7.21).
    D = {(0, 1): 4.0, (0, 2): 3.0, (1, 2): 5.0, (0, 3): 5.0, (1, 3): 3.0, (2, 3): 4.0}
    pairs = sorted(D)
    r = PairRanges(
        4,
        np.array([p[0] for p in pairs], dtype=np.intp),
        np.array([p[1] for p in pairs], dtype=np.intp),
        np.array([D[p] for p in pairs]),
    )
    np.testing.assert_allclose(trilateration(r), [[0, 0], [4, 0], [0, 3], [4, 3]], atol=1e-12)
    # The same circles with d34 = sqrt(52): the d3k test picks the lower intersection.
    D[(2, 3)] = math.sqrt(52.0)
    r = PairRanges(r.n_nodes, r.i, r.j, np.array([D[p] for p in pairs]))
    np.testing.assert_allclose(trilateration(r)[3], [4, -3], atol=1e-12)


def test_trilateration_clips_circles_that_miss() -> None:
    # d13 + d23 < d12: no intersection; sensor 3 goes on the baseline at x = d13, not beyond.
    r = PairRanges(3, np.array([0, 0, 1]), np.array([1, 2, 2]), np.array([10.0, 2.0, 3.0]))
    np.testing.assert_allclose(trilateration(r)[2], [2.0, 0.0])


def test_trilateration_of_noise_free_ranges_is_exact_in_the_papers_frame() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 10, (9, 2))
    out = trilateration(_ranges(pts))
    assert out[0] == pytest.approx([0.0, 0.0])
    assert out[1, 1] == pytest.approx(0.0)
    assert out[2, 1] > 0.0
    assert aligned_rmse(out, pts) < 1e-9


def test_classical_mds_and_mds_map_recover_noise_free_layouts() -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 10, (12, 2))
    assert aligned_rmse(classical_mds(_ranges(pts).matrix().toarray()), pts) < 1e-9
    # A grid with only short pairs: shortest paths are exact along rows and columns.
    grid = np.array([[x, y] for x in range(6) for y in range(6)], dtype=float)
    near = [(i, j) for i in range(36) for j in range(i + 1, 36) if np.hypot(*(grid[i] - grid[j])) < 1.5]
    approx = mds_map(_ranges(grid, near))
    assert aligned_rmse(approx, grid) < 0.5
    assert aligned_rmse(mds_map(_ranges(grid, near), landmarks=8), grid) < 0.6


def test_smacof_refines_mds_map_to_the_exact_layout() -> None:
    grid = np.array([[x, y] for x in range(6) for y in range(6)], dtype=float)
    near = [(i, j) for i in range(36) for j in range(i + 1, 36) if np.hypot(*(grid[i] - grid[j])) < 2.3]
    r = _ranges(grid, near)
    start = mds_map(r)
    refined = smacof(r, start, iterations=2000, tol=1e-12)
    assert aligned_rmse(refined, grid) < min(1e-3, aligned_rmse(start, grid))


def test_disconnected_parts_are_laid_out_apart() -> None:
    pts = np.array([[0, 0], [1, 0], [0, 1], [50, 50], [51, 50], [50, 51]], dtype=float)
    r = _ranges(pts, [(0, 1), (0, 2), (1, 2), (3, 4), (3, 5), (4, 5)])
    out = mds_map(r)
    assert np.isfinite(out).all()
    assert aligned_rmse(out[:3], pts[:3]) < 1e-9


@pytest.mark.parametrize("n", [60, 400])  # a dense eigh below LANCZOS_MDS_LIMIT, Lanczos above
def test_classical_mds_equals_the_textbook_double_centring_on_noisy_distances(n: int) -> None:
    rng = np.random.default_rng(4)
    pts = rng.uniform(0.0, 30.0, (n, 2))
    D = np.hypot(*(pts[:, None, :] - pts[None, :, :]).transpose(2, 0, 1))
    noise = rng.lognormal(0.0, 0.2, D.shape)
    D = D * np.sqrt(noise * noise.T)  # symmetric, no longer Euclidean
    J = np.eye(n) - 1.0 / n
    w, V = np.linalg.eigh(-0.5 * J @ (D * D) @ J)
    want = V[:, [-1, -2]] * np.sqrt(w[[-1, -2]])
    got = classical_mds(D)
    signs = np.sign((got * want).sum(axis=0))  # each eigenvector is defined up to its sign
    np.testing.assert_allclose(got * signs, want, atol=1e-9)


def test_smacof_steps_equal_dense_guttman_transforms() -> None:
    # Weighted SMACOF's iterate X <- V^+ B(X) X, written out densely, for a few steps.
    rng = np.random.default_rng(4)
    truth = rng.uniform(0.0, 20.0, (30, 2))
    i, j = np.triu_indices(30, 1)
    keep = np.hypot(*(truth[i] - truth[j]).T) < 9.0
    i, j = i[keep], j[keep]
    d = np.hypot(*(truth[i] - truth[j]).T) * np.exp(rng.normal(0.0, 0.1, i.shape[0]))
    start = truth + rng.normal(0.0, 2.0, truth.shape)
    got = smacof(PairRanges(30, i, j, d), start, iterations=5, tol=0.0)
    w = d**-2.0
    W = np.zeros((30, 30))
    W[i, j] = W[j, i] = w
    V = np.diag(W.sum(axis=1)) - W
    X = start - start.mean(axis=0)
    for _ in range(5):
        D = np.hypot(*(X[:, None, :] - X[None, :, :]).transpose(2, 0, 1))
        Bw = np.zeros((30, 30))
        Bw[i, j] = Bw[j, i] = w * d / D[i, j]
        B = np.diag(Bw.sum(axis=1)) - Bw
        X = np.linalg.pinv(V) @ B @ X
    want = X - X.mean(axis=0)
    assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max()


def test_smacof_lengths_are_hypot_to_an_ulp() -> None:
    from snapd.estimator.starts import _lengths

    rng = np.random.default_rng(12)
    dx, dy = rng.normal(0.0, 50.0, 10_000), rng.normal(0.0, 50.0, 10_000)
    want = np.hypot(dx, dy)
    assert np.all(np.abs(_lengths(dx, dy) - want) <= np.spacing(want))


def test_landmark_mds_map_is_the_same_with_the_graph_taken_as_undirected(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from scipy.sparse import csgraph

    rng = np.random.default_rng(13)
    pts = rng.uniform(0.0, 60.0, (400, 2))
    near = [(i, j) for i in range(400) for j in range(i + 1, 400) if np.hypot(*(pts[i] - pts[j])) < 9.0]
    r = _ranges(pts, near)
    got = mds_map(r, landmarks=12)
    real = csgraph.dijkstra

    def undirected(G: object, directed: bool = True, indices: int | None = None) -> np.ndarray:
        assert directed  # the symmetric matrix taken as it is
        return np.asarray(real(G, directed=False, indices=indices))

    monkeypatch.setattr(csgraph, "dijkstra", undirected)
    assert np.array_equal(mds_map(r, landmarks=12), got)
