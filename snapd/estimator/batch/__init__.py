"""The batch solve: every sample at once (the paper's eq. 4-10, generalized).

- ``pipeline``: links, starts, the solve from each start, offsets and the shadowing slope (``fit``)
- ``solver``: the problem, robust Levenberg-Marquardt and the paper's Gauss-Newton
- ``normal_equations``: the normal equations in one fixed sparse pattern, and their solve
- ``report``: from a fit to ``Positions`` (frame, covariances, bounds, trust flags)
- ``resampling``: a residual bootstrap of small networks' covariances

Callers outside the estimator use ``snapd.estimator.locate``.
"""
