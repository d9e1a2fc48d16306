"""Excess loss: links that lose power to walls and bodies in their way (issue 12, the walled hall).

A blocked link receives less than eq. 1 predicts, never more: its residual is the line-of-sight
noise plus an excess loss ``-x``, ``x >= 0``. The line-of-sight links follow Huber's density (the
batch solve's loss), the blocked ones the line-of-sight noise shifted by an exponential excess
loss of mean ``scale`` (whitened units). With ``weight`` the share of blocked links, each link's
cost is the negative log of the mixture::

    rho(u) = -log((1 - weight) exp(-huber(u)) + weight Z f(u))

where ``u`` is the whitened residual signed so that a loss is negative, ``Z`` Huber's normalizing
constant (so that ``weight`` is the mixture's own weight) and ``f`` the exponentially modified
Gaussian ``f(u) = exp(u/scale + 1/(2 scale²)) Phi(-u - 1/scale) / scale``. With ``weight`` 0 it
is Huber's loss exactly. Its tail on the loss side is linear with slope ``1/scale``: a link that
claims a long distance because a wall took 12 dB pulls with a bounded force, which the log-domain
residual under Huber's loss (slope ``k`` on every outlier) does not achieve when most of a
network's long links are blocked.

The weight and the scale are the data's: ``estimate`` maximizes the mixture's likelihood of the
residuals of a fit (a profile over a grid of scales, the weight by EM at each), and the pipeline
keeps the mixture only when a likelihood-ratio test against Huber (weight 0) says it explains the
residuals (``significant``). A network without walls keeps weight 0 and the old answer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import log_ndtr

from snapd.estimator.model import FloatArray
from snapd.estimator.robust import huber_cost, huber_weights

# The scales (whitened units: the excess loss's mean over the link's std) that ``estimate``
# profiles over, and the largest share of blocked links it considers.
SCALES = np.geomspace(0.5, 12.0, 33)
MAX_WEIGHT = 0.9
# The likelihood-ratio statistic 2 (cost_huber - cost_mixture) the mixture must exceed: chi² with
# 2 degrees of freedom at 1e-4 (weight on its boundary makes the true level lower still).
CRITICAL = 18.4
# "auto" fits the mixture up to this many nodes (as ``offsets.AUTO_LIMIT``): beyond, the test sees
# any departure of the loss-side tail from Huber's density (285,000 links of symmetric Student t
# residuals pass it) and its profile costs seconds (ask for it with "on").
AUTO_LIMIT = 1000
# EM iterations for the weight at each scale.
EM_ROUNDS = 60
_LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def huber_normalizer(k: float | None) -> float:
    """``Z = integral exp(-huber(u)) du``: sqrt(2 pi) for least squares."""
    if k is None:
        return math.sqrt(2.0 * math.pi)
    inner = math.sqrt(2.0 * math.pi) * math.erf(k / math.sqrt(2.0))
    return inner + 2.0 * math.exp(-0.5 * k * k) / k


def _huber_rho(u: FloatArray, k: float | None) -> FloatArray:
    if k is None:
        return np.asarray(0.5 * u * u, dtype=np.float64)
    a = np.abs(u)
    return np.asarray(np.where(a <= k, 0.5 * u * u, k * a - 0.5 * k * k), dtype=np.float64)


def _log_emg(u: FloatArray, scale: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``log f(u)``, its first and (minus) second derivative (``f`` log-concave: the latter in (0, 1))."""
    t = -u - 1.0 / scale
    log_phi_cdf = log_ndtr(t)
    logf = -math.log(scale) + u / scale + 0.5 / scale**2 + log_phi_cdf
    # Mills' ratio phi(t) / Phi(t), stable for large |t|.
    mills = np.exp(-0.5 * t * t - _LOG_SQRT_2PI - log_phi_cdf)
    d1 = 1.0 / scale - mills
    curvature = np.clip(mills * (t + mills), 1e-6, 1.0)
    return np.asarray(logf), np.asarray(d1), np.asarray(curvature)


@dataclass(frozen=True, slots=True)
class ExcessLoss:
    """The mixture loss on whitened residuals ``e``; ``sign`` +1 when a loss lowers the reading
    (dBm), -1 when it raises it (CC1000 ADC counts)."""

    weight: float
    scale: float
    k: float | None
    sign: float = 1.0

    def _parts(self, e: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        u = self.sign * e
        los = _huber_rho(u, self.k)
        logf, d1, curv = _log_emg(u, self.scale)
        a = math.log1p(-self.weight) - los
        b = math.log(max(self.weight, 1e-300)) + math.log(huber_normalizer(self.k)) + logf
        top = np.maximum(a, b)
        log_p = top + np.log(np.exp(a - top) + np.exp(b - top))
        gamma = np.exp(b - log_p)  # the posterior probability that the link is blocked
        return u, -log_p, gamma, np.stack([d1, curv])

    def cost(self, e: FloatArray) -> float:
        return float(self._parts(e)[1].sum())

    def costs(self, e: FloatArray) -> FloatArray:
        return self._parts(e)[1]

    def blocked(self, e: FloatArray) -> FloatArray:
        """The posterior probability of each link to be blocked."""
        return self._parts(e)[2]

    def psi(self, e: FloatArray) -> FloatArray:
        """``d rho / d e``."""
        u, _, gamma, (d1, _) = self._parts(e)
        psi_los = huber_weights(u, self.k) * u
        return np.asarray(self.sign * ((1.0 - gamma) * psi_los - gamma * d1), dtype=np.float64)

    def weights(self, e: FloatArray) -> FloatArray:
        """Positive Gauss-Newton weights: Huber's IRLS weight on the line-of-sight share, the
        blocked density's curvature on the blocked share (the mixture itself is not convex)."""
        u, _, gamma, (_, curv) = self._parts(e)
        return np.asarray((1.0 - gamma) * huber_weights(u, self.k) + gamma * curv, dtype=np.float64)


def link_cost(e: FloatArray, k: float | None, loss: ExcessLoss | None) -> float:
    return huber_cost(e, k) if loss is None else loss.cost(e)


def link_psi(e: FloatArray, k: float | None, loss: ExcessLoss | None) -> FloatArray:
    return huber_weights(e, k) * e if loss is None else loss.psi(e)


def link_weights(e: FloatArray, k: float | None, loss: ExcessLoss | None) -> FloatArray:
    return huber_weights(e, k) if loss is None else loss.weights(e)


@dataclass(frozen=True, slots=True)
class Estimate:
    """The mixture fitted to residuals: its loss, and its cost's gain over Huber's."""

    loss: ExcessLoss
    gain: float  # sum huber - sum rho >= 0 on the residuals it was fitted to

    @property
    def significant(self) -> bool:
        """The likelihood-ratio test against Huber's loss: ``2 gain > CRITICAL``."""
        return 2.0 * self.gain > CRITICAL


def estimate(e: FloatArray, k: float | None, sign: float = 1.0) -> Estimate:
    """The weight and scale of maximum likelihood for whitened residuals ``e`` (profile over
    ``SCALES``, the weight by EM at each scale)."""
    u = sign * np.asarray(e, dtype=np.float64)
    los = _huber_rho(u, k)
    base = float(los.sum())
    log_z = math.log(huber_normalizer(k))
    best = (0.0, float(SCALES[0]), base)
    for scale in SCALES:
        logf = _log_emg(u, float(scale))[0] + log_z
        # log-likelihood ratio per link of the blocked component against the line-of-sight one
        ratio = np.exp(np.clip(logf + los, -700.0, 700.0))
        # The log-likelihood is concave in the weight: no blocked share helps at this scale when
        # its slope at weight 0, sum(ratio - 1), is not positive.
        if float(ratio.sum()) <= ratio.shape[0]:
            continue
        w = 0.1
        for _ in range(EM_ROUNDS):
            gamma = w * ratio / (1.0 - w + w * ratio)
            w_new = min(float(gamma.mean()), MAX_WEIGHT)
            if abs(w_new - w) < 1e-6:
                w = w_new
                break
            w = w_new
        if w <= 1e-9:
            continue
        cost = base - float(np.log1p(w * (ratio - 1.0)).sum())
        if cost < best[2]:
            best = (w, float(scale), cost)
    w, scale, cost = best
    if w <= 1e-9:
        return Estimate(ExcessLoss(0.0, scale, k, sign), 0.0)
    return Estimate(ExcessLoss(w, scale, k, sign), base - cost)
