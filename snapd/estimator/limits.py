"""Network sizes at which the estimator changes method, shared by the batch solve and the recursive
estimator (each named once; the offsets' cap is ``offsets.AUTO_LIMIT``)."""

from __future__ import annotations

# Normal equations with up to this many unknowns are assembled and solved dense (numpy), above
# sparse (L D L' in the batch solve, LU in the relinearization): below it the dense products and
# solve beat the sparse ones' bookkeeping.
DENSE_LIMIT = 400
