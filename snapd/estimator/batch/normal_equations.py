"""The batch solve's linear algebra: normal equations in one fixed sparse pattern, and their solve.

Every Levenberg-Marquardt step of one problem has a matrix with the same sparsity: ``J' W J`` of
the link and prior Jacobians, the second-order (curvature) blocks of the linked pairs and the
damped diagonal. ``NormalAssembler`` works out that pattern once (upper triangle, compressed
columns, as the factorization takes it) and, for every row of the Jacobians, which entries its
products land in; a step then costs one weighted ``bincount`` instead of sparse matrix products,
transposes and sums with their conversions. ``LinearSolver`` factorizes the matrices of one
solve as ``L D L'`` (QDLDL) with one symbolic analysis for all of them.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
import qdldl
import scipy.sparse as sp

from snapd.estimator.arrays import unique_ints
from snapd.estimator.model import FloatArray, IntArray

Int64Array = npt.NDArray[np.int64]


class UpperMatrix:
    """A symmetric matrix stored as its upper triangle (CSC, sorted): pattern fixed, data free."""

    def __init__(self, n: int, keys: Int64Array) -> None:
        self.n = n
        self.keys = keys  # column-major keys col * n + row (row <= col), sorted
        self.indptr = np.searchsorted(keys, np.arange(n + 1, dtype=np.int64) * n).astype(np.int32)
        self.indices = (keys % n).astype(np.int32)
        self.rows = self.indices.astype(np.intp)
        self.cols = (keys // n).astype(np.intp)
        self.diagonal_at = self.locate(np.arange(n, dtype=np.int64), np.arange(n, dtype=np.int64))

    def locate(self, rows: Int64Array, cols: Int64Array) -> IntArray:
        """Index into the data of each entry (row <= col); -1 where the pattern lacks it."""
        key = cols * self.n + rows
        at = np.searchsorted(self.keys, key)
        ok = at < self.keys.shape[0]
        found = np.zeros(key.shape[0], dtype=bool)
        found[ok] = self.keys[at[ok]] == key[ok]
        return np.where(found, at, -1).astype(np.intp)

    def csc(self, data: FloatArray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))

    def matvec(self, data: FloatArray, x: FloatArray) -> FloatArray:
        """``M x`` of the full symmetric matrix: ``U x + U' x - diag(U) x`` (two compiled products)."""
        U = self.csc(data)
        y = U @ x + U.T @ x - data[self.diagonal_at] * x
        return np.asarray(y, dtype=np.float64)


def _row_pairs(J: sp.csr_matrix) -> tuple[IntArray, IntArray, IntArray]:
    """Every pair (a, b) of stored entries of one row with ``col a <= col b``: positions into
    ``J.data`` and the row, grouped by the rows' entry counts to stay vectorized."""
    counts = np.diff(J.indptr)
    out_a: list[IntArray] = []
    out_b: list[IntArray] = []
    out_r: list[IntArray] = []
    for q in np.unique(counts):
        if q == 0:
            continue
        rows = np.flatnonzero(counts == q)
        pos = J.indptr[rows][:, None] + np.arange(q)[None, :]  # (rows, q)
        ia, ib = np.triu_indices(int(q))
        pa = pos[:, ia].reshape(-1)
        pb = pos[:, ib].reshape(-1)
        # Sorted column indices within a row make triu of positions the upper triangle of columns.
        out_a.append(pa)
        out_b.append(pb)
        out_r.append(np.repeat(rows, ia.shape[0]))
    if not out_a:
        empty = np.zeros(0, dtype=np.intp)
        return empty, empty, empty
    return (
        np.concatenate(out_a).astype(np.intp),
        np.concatenate(out_b).astype(np.intp),
        np.concatenate(out_r).astype(np.intp),
    )


class _Products:
    """Where the products of one Jacobian's rows land in the fixed pattern."""

    def __init__(self, J: sp.csr_matrix, upper: UpperMatrix | None) -> None:
        J.sort_indices()
        self.indptr = J.indptr.copy()
        self.indices = J.indices.copy()
        self.a, self.b, self.row = _row_pairs(J)
        ca = J.indices[self.a].astype(np.int64)
        cb = J.indices[self.b].astype(np.int64)
        self.entry_rows, self.entry_cols = np.minimum(ca, cb), np.maximum(ca, cb)
        self.target = upper.locate(self.entry_rows, self.entry_cols) if upper is not None else None

    def matches(self, J: sp.csr_matrix) -> bool:
        return np.array_equal(self.indptr, J.indptr) and np.array_equal(self.indices, J.indices)

    def embedding(self, J: sp.csr_matrix) -> IntArray | None:
        """Where each stored entry of ``J`` (same shape, sorted) sits among this pattern's entries;
        None unless J's pattern is a subset of it (entries that became exactly zero and were
        dropped). The products of the embedded data then equal those of J: the missing ones are 0."""
        if J.indptr.shape != self.indptr.shape:
            return None
        n_cols = np.int64(J.shape[1])
        rows = np.repeat(np.arange(J.shape[0], dtype=np.int64), np.diff(J.indptr))
        keys = rows * n_cols + J.indices
        ref_rows = np.repeat(np.arange(J.shape[0], dtype=np.int64), np.diff(self.indptr))
        ref_keys = ref_rows * n_cols + self.indices
        at = np.searchsorted(ref_keys, keys)
        if np.any(at >= ref_keys.shape[0]) or not np.array_equal(ref_keys[at], keys):
            return None
        return np.asarray(at, dtype=np.intp)


class NormalAssembler:
    """``J' W J + PJ' PW PJ`` (+ curvature blocks of the linked pairs) in one fixed upper pattern.

    ``pairs`` (i, j) are the node pairs whose 2x2 position blocks take the curvature term. A
    Jacobian whose pattern is a subset of the located one (a derivative that became exactly zero
    and was dropped) has its data laid out in the located pattern, zeros included; any other
    pattern gets its products located anew, and one with entries outside the pattern widens it.
    """

    def __init__(self, n_state: int, J: sp.csr_matrix, PJ: sp.csr_matrix, i: IntArray, j: IntArray) -> None:
        self.n = n_state
        self._i = i.astype(np.int64)
        self._j = j.astype(np.int64)
        link = _Products(sp.csr_matrix(J), None)
        prior = _Products(sp.csr_matrix(PJ), None)
        crow, ccol = self._curvature_entries()
        diag = np.arange(n_state, dtype=np.int64)
        keys = unique_ints(
            np.concatenate(
                [
                    link.entry_cols * n_state + link.entry_rows,
                    prior.entry_cols * n_state + prior.entry_rows,
                    ccol * n_state + crow,
                    diag * n_state + diag,
                ]
            )
        )
        self.pattern = UpperMatrix(n_state, keys)
        self._curv_target = self.pattern.locate(crow, ccol)
        self._link = self._locate(link)
        self._prior = self._locate(prior)
        # Jacobian patterns seen that are subsets of the located ones: (indptr, indices, where).
        self._embedded: dict[str, tuple[IntArray, IntArray, IntArray]] = {}

    def _locate(self, products: _Products) -> _Products:
        products.target = self.pattern.locate(products.entry_rows, products.entry_cols)
        return products

    def _curvature_entries(self) -> tuple[Int64Array, Int64Array]:
        """Per link, ten upper entries: (i,i) x3, (j,j) x3, the (i,j) block x4."""
        i2, j2 = 2 * self._i, 2 * self._j
        rows = [i2, i2, i2 + 1, j2, j2, j2 + 1]
        cols = [i2, i2 + 1, i2 + 1, j2, j2 + 1, j2 + 1]
        for ra, cb in ((0, 0), (0, 1), (1, 0), (1, 1)):
            r, c = i2 + ra, j2 + cb
            rows.append(np.minimum(r, c))
            cols.append(np.maximum(r, c))
        return np.stack(rows, axis=1).reshape(-1), np.stack(cols, axis=1).reshape(-1)

    def _products_for(self, J: sp.csr_matrix, which: str) -> tuple[_Products, FloatArray]:
        """The products' locations for J and J's data laid out in their pattern."""
        current: _Products = self._link if which == "link" else self._prior
        if current.matches(J):
            return current, J.data
        seen = self._embedded.get(which)
        if seen is not None and np.array_equal(seen[0], J.indptr) and np.array_equal(seen[1], J.indices):
            at = seen[2]
        else:
            embedded = current.embedding(J)
            if embedded is None:
                fresh = _Products(J, self.pattern)
                assert fresh.target is not None
                if np.any(fresh.target < 0):
                    raise PatternGrew
                if which == "link":
                    self._link = fresh
                else:
                    self._prior = fresh
                self._embedded.pop(which, None)
                return fresh, J.data
            at = embedded
            self._embedded[which] = (J.indptr.copy(), J.indices.copy(), at)
        data = np.zeros(current.indices.shape[0])
        data[at] = J.data
        return current, data

    def gauss_newton(self, J: sp.csr_matrix, w: FloatArray, PJ: sp.csr_matrix, pw: FloatArray) -> FloatArray:
        """Data of ``J' diag(w) J + PJ' diag(pw) PJ`` in the pattern."""
        data = np.zeros(self.pattern.keys.shape[0])
        for M, weights, which in ((J, w, "link"), (PJ, pw, "prior")):
            if M.nnz == 0:
                continue
            M = sp.csr_matrix(M)
            M.sort_indices()
            pr, values_of = self._products_for(M, which)
            assert pr.target is not None
            values = weights[pr.row] * values_of[pr.a] * values_of[pr.b]
            data += np.bincount(pr.target, weights=values, minlength=data.shape[0])
        return data

    def curvature(self, c11: FloatArray, c12: FloatArray, c22: FloatArray) -> FloatArray:
        """Data of the curvature term from each link's 2x2 block ``[[c11, c12], [c12, c22]]``:
        the block on (i, i) and (j, j), its negative on (i, j)."""
        values = np.stack([c11, c12, c22, c11, c12, c22, -c11, -c12, -c12, -c22], axis=1).reshape(-1)
        data = np.bincount(self._curv_target, weights=values, minlength=self.pattern.keys.shape[0])
        return np.asarray(data, dtype=np.float64)


class PatternGrew(Exception):
    """A Jacobian entry outside the assembler's pattern (the caller builds a new assembler)."""


class LinearSolver:
    """``L D L'`` solves (QDLDL, AMD ordering) of symmetric matrices given as ``UpperMatrix`` data.

    The ordering and symbolic analysis are done at the first matrix and reused while the pattern
    stays the same (``update`` refactorizes numerically). Measured at N = 2000 (4000 unknowns):
    4.6 ms per step against 13 ms for SuperLU (symmetric mode, MMD ordering, diagonal pivots).
    """

    def __init__(self) -> None:
        self._factor: Any = None
        self._pattern: UpperMatrix | None = None

    def solve(self, upper: UpperMatrix, data: FloatArray, g: FloatArray) -> FloatArray:
        """Raises ``np.linalg.LinAlgError`` on a zero pivot."""
        matrix = upper.csc(data)
        try:
            if self._factor is not None and self._pattern is upper:
                self._factor.update(matrix, upper=True)
            else:
                self._factor = qdldl.Solver(matrix, upper=True)
                self._pattern = upper
        except RuntimeError as err:  # a zero pivot: no L D L' without pivoting
            self._factor = None
            self._pattern = None
            raise np.linalg.LinAlgError(str(err)) from None
        return np.asarray(self._factor.solve(g), dtype=np.float64)


def upper_of(A: sp.spmatrix) -> tuple[UpperMatrix, FloatArray]:
    """Any symmetric sparse matrix as an ``UpperMatrix`` and its data."""
    U = sp.triu(A, format="csc")
    U.sort_indices()
    n = U.shape[0]
    cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(U.indptr))
    keys = cols * n + U.indices.astype(np.int64)
    diag = np.arange(n, dtype=np.int64)
    full = np.union1d(keys, diag * n + diag)
    pattern = UpperMatrix(n, full)
    data = np.zeros(full.shape[0])
    data[np.searchsorted(full, keys)] = U.data
    return pattern, data
