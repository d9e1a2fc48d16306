"""The recursive estimator: positions updated after every report (the paper's eq. 11-14).

- ``estimator``: ``RecursiveEstimator``, the daemon's filter (bootstrap, admission, the updates)
- ``update``: eq. 11-14 as pure functions, and the covariance's low-rank down-dates
- ``links``: per-link running statistics (``LinkBook``) and small geometric helpers
- ``relinearize``: a robust Gauss-Newton re-solve of the link book from the filter's state
- ``report``: the filter's state as ``Positions`` (stage "streaming")

Callers outside the estimator use ``snapd.estimator.RecursiveEstimator``.
"""
