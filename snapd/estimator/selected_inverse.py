"""Selected entries of the inverse of a sparse symmetric matrix (Takahashi's equations).

The per-node 2x2 covariances are the diagonal blocks of the inverse of the position information.
A dense inverse costs O(n³) time and O(n²) memory; the blocks alone follow from one sparse
``L D L'`` factorization by Takahashi's recurrence (Takahashi, Fagan and Chin 1973; Erisman and
Tinney 1975), which computes ``Z = A^-1`` only on the pattern of ``L`` from the last column back:

    Z[S, j] = -Z[S, S] L[S, j]        Z[j, j] = 1 / D[j] - L[S, j]' Z[S, j]

where ``S`` are the rows below the diagonal in column ``j`` of ``L``. Every entry that the recurrence
reads lies in the pattern of ``L`` (elimination fills ``S x S``), so the work is the sum of |S|² over
the columns. The factorization is QDLDL's (AMD ordering, no pivoting).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import numpy.typing as npt
import qdldl
import scipy.sparse as sp
from scipy.linalg.lapack import dtrtri

from snapd.estimator.model import FloatArray, IntArray


class NotFactorizable(ValueError):
    """The matrix has no pivot-free symmetric factorization (the caller falls back)."""


class SelectedInverse:
    """``A^-1`` on the pattern of ``A``'s sparse factor: look entries up with ``entries``."""

    def __init__(self, A: sp.spmatrix) -> None:
        upper = sp.triu(A, format="csc")
        upper.sort_indices()
        n = upper.shape[0]
        try:
            factor = qdldl.Solver(upper, upper=True)
        except RuntimeError as err:  # a zero pivot
            raise NotFactorizable(str(err)) from None
        strict, d, perm = factor.factors()
        d = np.asarray(d, dtype=np.float64)
        if not np.all(np.isfinite(d)) or np.any(d == 0.0):
            raise NotFactorizable("zero pivot")
        # A = P (I + L) D (I + L)' P' with P[perm[i], i] = 1, so A^-1[a, b] = Z[q[a], q[b]] where
        # Z is the inverse of (I + L) D (I + L)' and q the inverse permutation.
        self._n = n
        self._factor = factor
        self.smallest_pivot = float(np.abs(d).min())
        self._q = np.argsort(np.asarray(perm, dtype=np.int64))
        L = sp.csc_matrix(strict + sp.identity(n, format="csc"))
        L.sort_indices()
        indptr = L.indptr.astype(np.int64)
        rows = L.indices.astype(np.int64)
        if np.any(rows[indptr[:-1]] != np.arange(n)):
            raise NotFactorizable("the factor lacks a diagonal entry")
        cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
        # Column-major keys of the pattern, sorted because the columns are (CSC, sorted rows).
        self._keys = cols * n + rows
        self._z = _takahashi(indptr, rows, np.asarray(L.data, dtype=np.float64), d, self._keys, n)

    def solve(self, b: FloatArray) -> FloatArray:
        """``A^-1 b`` for one right-hand side."""
        return np.asarray(self._factor.solve(np.ascontiguousarray(b, dtype=np.float64)), dtype=np.float64)

    def entries(self, a: IntArray, b: IntArray) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """``A^-1[a, b]`` per pair and whether each pair lies in the pattern (0 where it does not)."""
        qa, qb = self._q[a], self._q[b]
        key = np.minimum(qa, qb) * self._n + np.maximum(qa, qb)
        idx = np.minimum(np.searchsorted(self._keys, key), self._keys.shape[0] - 1)
        found = self._keys[idx] == key
        return np.where(found, self._z[idx], 0.0), found


def _takahashi(
    indptr: npt.NDArray[np.int64],
    rows: npt.NDArray[np.int64],
    ldata: FloatArray,
    d: FloatArray,
    keys: npt.NDArray[np.int64],
    n: int,
) -> FloatArray:
    """Z on the pattern of L (same layout as ``ldata``), one supernode at a time from the last back.

    A supernode is a run of columns ``J = j0..j1`` whose structures nest (column j's rows below
    the diagonal are ``j + 1..j1`` and the rows ``S`` of column j1): ``L[J + S, J]`` is a dense
    trapezoid, unit lower triangular ``L_JJ`` over ``L_SJ``. With ``M = L_SJ L_JJ^-1`` the
    column recurrence of all of J at once reads (the same equations, in dense blocks):

        Z[S, J] = -Z[S, S] M        Z[J, J] = L_JJ^-T D_J^-1 L_JJ^-1 - M' Z[S, J]

    ``Z[S, S]`` lies in the pattern of later columns and is looked up there. N = 10,000's factor
    (20,000 columns, 1.3 M entries) has 4,800 supernodes.
    """
    z = np.zeros(ldata.shape[0])
    counts = np.diff(indptr)
    first_below = np.where(counts > 1, rows[np.minimum(indptr[:-1] + 1, rows.shape[0] - 1)], -1)
    # Column j continues the supernode of column j + 1's predecessor when its structure is {j + 1}
    # and column j + 1's: the parent is j + 1 and the counts differ by one (the structure of a
    # column less its parent lies in the parent's).
    continues = np.zeros(n, dtype=bool)
    continues[1:] = (first_below[:-1] == np.arange(1, n)) & (counts[:-1] == counts[1:] + 1)
    starts = np.flatnonzero(~continues)
    ends = np.append(starts[1:], n) - 1
    # Each entry's place in its supernode's dense trapezoid: row r (J first, then S), column c.
    # (int32 where it holds them: four such arrays of 1.3 M entries at N = 10,000 are 40 MB in int64)
    index = np.dtype(np.int32) if ldata.shape[0] < 2**31 else np.dtype(np.int64)
    column: npt.NDArray[np.signedinteger[Any]] = np.repeat(np.arange(n).astype(index), counts)
    first: npt.NDArray[np.signedinteger[Any]] = np.repeat(starts.astype(index), ends - starts + 1)
    c_all = column - first[column]
    r_all = np.arange(ldata.shape[0]).astype(index) - indptr.astype(index)[column] + c_all
    del column
    for j0, j1 in zip(starts[::-1].tolist(), ends[::-1].tolist(), strict=True):
        lo, hi = int(indptr[j0]), int(indptr[j1 + 1])
        s = rows[int(indptr[j1]) + 1 : int(indptr[j1 + 1])]
        k = s.shape[0]
        w = j1 - j0 + 1
        if w == 1:
            if k == 0:
                z[lo] = 1.0 / d[j0]
                continue
            lcol = ldata[lo + 1 : hi]
            zs = -(_lookup(z, keys, s, n) @ lcol)
            z[lo + 1 : hi] = zs
            z[lo] = 1.0 / d[j0] - float(lcol @ zs)
            continue
        r, c = r_all[lo:hi], c_all[lo:hi]
        trapezoid = np.zeros((w + k, w))
        trapezoid[r, c] = ldata[lo:hi]
        ljj = trapezoid[:w]
        inverse, info = dtrtri(ljj, lower=1, unitdiag=1)
        if info != 0:
            raise NotFactorizable("a singular diagonal block in the factor")
        out = np.empty((w + k, w))
        block = inverse.T @ (inverse / d[j0 : j1 + 1, None])
        if k:
            m = trapezoid[w:] @ inverse  # L_SJ L_JJ^-1
            zsj = -(_lookup(z, keys, s, n) @ m)
            out[w:] = zsj
            block -= m.T @ zsj
        out[:w] = block
        z[lo:hi] = out[r, c]
    return z


def _lookup(z: FloatArray, keys: npt.NDArray[np.int64], s: npt.NDArray[np.int64], n: int) -> FloatArray:
    """Z[S, S] (S sorted) from the lower triangle: entry (r, c) with r >= c sits in column c, row
    r; each entry above the diagonal is looked up once and mirrored."""
    k = s.shape[0]
    a, b = _upper_indices(k)
    want = s[a] * n + s[b]
    idx = np.searchsorted(keys, want)
    if np.any(keys[np.minimum(idx, keys.shape[0] - 1)] != want):
        raise NotFactorizable("the factor's pattern is not closed under elimination")
    out = np.empty((k, k))
    out[a, b] = out[b, a] = z[idx]
    return out


@functools.lru_cache(maxsize=512)
def _upper_indices(k: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    a, b = np.triu_indices(k)
    return a, b
