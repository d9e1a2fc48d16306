"""Network sizes at which the estimator changes method, shared by the batch solve and the recursive
estimator (each named once; the offsets' cap is ``offsets.AUTO_LIMIT``)."""

from __future__ import annotations

# Normal equations with up to this many unknowns are assembled and solved dense (numpy), above
# sparse (L D L' in the batch solve, LU in the relinearization): below it the dense products and
# solve beat the sparse ones' bookkeeping.
DENSE_LIMIT = 400
# Up to this many nodes several starts are tried and the best likelihood kept: the batch solve's
# three layouts (MDS-MAP, weighted and unweighted SMACOF) and the recursive estimator's restarts
# from them (small networks are the multimodal ones). Above, MDS-MAP refined by weighted SMACOF
# only: each extra start is another full solve, and landmark MDS-MAP alone folds large sparse
# networks, which the solve does not unfold (docs/estimation.md).
MULTI_START_LIMIT = 1000
