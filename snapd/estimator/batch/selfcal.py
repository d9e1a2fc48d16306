"""Self-calibration: eq. 1's ``a`` and ``c`` estimated with the positions (docs/estimation.md).

The handed calibration is a Gaussian prior: ``a ~ N(a0, (PRIOR_A_REL |a0|)²)``,
``c ~ N(c0, PRIOR_C_DB²)`` (in dB: in CC1000 ADC counts, times their 6.65 counts per dB, as every
threshold on ``c`` here). The refinement is a global correction ``(da, dc)`` of every link's
``a_l`` and ``c_l`` (per-sensor calibrations keep their differences). What the data can determine:

- with anchors (the absolute frame), ``a`` and ``c`` both: the anchors fix the scale, so a common
  shift of the RSSI is ``c`` and the growth of the RSSI's loss with distance is ``a``;
- anchor-free, ``c`` and the network's scale trade off exactly (``c - a log10 k`` and every
  distance times ``k`` predict the same RSSI), so ``c`` stays the handed one and sets the scale;
  ``a`` is fixed by the spread of the distances only as far as a power transform of the distances
  (``d^(a0/a)``) does not fit a plane layout as well: weakly in small or ring-shaped networks.

Whether a parameter is determined is judged by its Fisher information: the data-only marginal std
of the parameter (positions, offsets and, anchor-free, ``c`` with the scale profiled out) must be
at most ``AUTO_STD_RATIO`` of the prior's. The estimate alternates a profile Gauss-Newton step for
``(da, dc)`` (the joint normal equations with the positions' response) and a warm Levenberg-
Marquardt re-solve of the positions at the new calibration, until the step is small.

The same information gives a check that runs even when refinement is off: the data-only estimate
of the identifiable parameters and a chi-square statistic against the handed values; a material and
significant difference is a warning in the positions' ``info``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from snapd.estimator.batch import solver
from snapd.estimator.excess import link_psi, link_weights
from snapd.estimator.model import MIN_DISTANCE_M, Channel, FloatArray, distances
from snapd.estimator.options import Calibrate
from snapd.estimator.robust import huber_weights

# The prior's widths. A handed calibration is a fit elsewhere (another room, another campaign, an
# environment profile): published indoor path-loss exponents span about 1.6-4 (so n_p 2.3 +- 0.6,
# 25 % of a), and the RSSI at 1 m differs between radios, antennas and mountings by several dB
# (Patwari's office: the paper's and a free fit differ by 2.4 dB; the ring is 13 dB below them).
PRIOR_A_REL = 0.25
PRIOR_C_DB = 6.0
# "auto" refines a parameter when the data alone determine it to this share of the prior's std
# (the data then carry at least four times the prior's information on it).
AUTO_STD_RATIO = 0.5
# The check's warning: significant at this chi-square level AND material (a off by this share, or
# c by this many dB), so that a large network does not warn about a difference nobody would notice.
CHECK_CHI2 = {1: 10.83, 2: 13.82}  # p = 0.001
CHECK_A_REL = 0.10
CHECK_C_DB = 3.0
# Up to this many nodes (the joint normal equations are dense here).
LIMIT_NODES = 300
ROUNDS = 12
TOL_A_REL = 1e-3
TOL_C_DB = 0.01


@dataclass(frozen=True, slots=True)
class Check:
    """The data-only estimate of the identifiable parameters against the handed ones."""

    a: float  # the data's a (the handed one anchor-free when a is not determined)
    a_std: float  # its data-only marginal std (inf when not determined)
    c: float | None  # None anchor-free: c is not identifiable without a known distance
    c_std: float | None
    statistic: float  # chi-square of the difference
    dof: int
    contradicts: bool


@dataclass(frozen=True, slots=True)
class Refinement:
    """The outcome of self-calibration (``refined`` empty: nothing was refined)."""

    a0: float
    c0: float
    da: float
    dc: float
    a_std: float | None
    c_std: float | None
    refined: tuple[str, ...]  # "a", "c"
    rounds: int
    check: Check | None
    reason: str
    per_db: float = 1.0  # c's units per dB (CC1000 ADC counts: 6.65): the dB widths below scale by it

    def info(self) -> dict[str, object]:
        out: dict[str, object] = {"refined": list(self.refined), "reason": self.reason}
        if self.refined:
            out.update(a=self.a0 + self.da, c=self.c0 + self.dc, a_std=self.a_std, c_std=self.c_std)
            out["rounds"] = self.rounds
        out["prior"] = {
            "a": self.a0,
            "c": self.c0,
            "a_std": PRIOR_A_REL * abs(self.a0),
            "c_std": PRIOR_C_DB * self.per_db,
        }
        if self.check is not None:
            ch = self.check
            out["check"] = {
                "a": ch.a,
                "a_std": ch.a_std if math.isfinite(ch.a_std) else None,
                "c": ch.c,
                "c_std": ch.c_std,
                "chi2": ch.statistic,
                "dof": ch.dof,
                "contradicts": ch.contradicts,
            }
        return out


# A refinement that moved a by this share or c by this many dB re-tries the starts (``moved``).
MOVED_A_REL = 0.05
MOVED_C_DB = 1.5


def moved(ref: Refinement) -> bool:
    """The calibration moved enough that the starts, laid out with the handed one, may mislead."""
    return abs(ref.da) > MOVED_A_REL * abs(ref.a0) or abs(ref.dc) > MOVED_C_DB * ref.per_db


def shifted(channel: Channel, da: float, dc: float) -> Channel:
    return Channel(a=channel.a + da, c=channel.c + dc)


@dataclass(frozen=True, slots=True)
class _System:
    """Joint normal equations over ``[state, da, dc]`` at one solve, unscaled, without the
    calibration's prior."""

    F: FloatArray
    g: FloatArray
    n_state: int


def _system(p: solver.Problem, result: solver.BatchResult) -> _System:
    """``F = [J_s J_a J_c]' W [J_s J_a J_c]`` (+ the state's priors), ``g = J' W e``."""
    v = solver.result_state(p, result)
    e, J = solver.link_residuals(p, v)
    pe, PJ, robust = solver.prior_rows(p, v)
    w = link_weights(e, p.huber_k, p.excess)
    psi = link_psi(e, p.huber_k, p.excess)
    pw = np.where(robust > 0, huber_weights(pe, p.offset_huber_k), 1.0)
    d = np.maximum(distances(result.positions, p.links.tx, p.links.rx), MIN_DISTANCE_M)
    Jt = np.stack([np.log10(d), np.ones_like(d)], axis=1) / p.sigma[:, None]
    # Sparse products: J is (links x state) with 4-6 non-zeros per row; F is (state + 2) square.
    WJ = sp.csr_matrix(sp.diags(w) @ J)
    Fss = (J.T @ WJ + PJ.T @ sp.diags(pw) @ PJ).toarray()
    Fst = np.asarray(WJ.T @ Jt)
    Ftt = Jt.T @ (w[:, None] * Jt)
    F = np.block([[Fss, Fst], [Fst.T, Ftt]])
    gs = np.asarray(J.T @ psi + PJ.T @ (pw * pe)).ravel()
    g = np.concatenate([gs, Jt.T @ psi])
    return _System(F, g, p.n_state)


def _pinv(M: FloatArray) -> FloatArray:
    """Pseudo-inverse after Jacobi scaling (positions in m, a and c in dB: different sizes)."""
    s = np.sqrt(np.maximum(np.diag(M), 1e-300))
    Ms = M / s[:, None] / s[None, :]
    vals, vecs = np.linalg.eigh(0.5 * (Ms + Ms.T))
    keep = vals > 1e-9 * max(float(vals.max()), 1e-300)
    inv = (vecs[:, keep] / vals[keep]) @ vecs[:, keep].T
    return np.asarray(inv / s[:, None] / s[None, :], dtype=np.float64)


def _marginal(sys: _System, free: tuple[int, ...]) -> FloatArray:
    """Data-only covariance of the calibration's parameters ``free`` (0: a, 1: c) with the state
    and the other calibration parameters that are free profiled out."""
    ns = sys.n_state
    cols = list(range(ns)) + [ns + k for k in free]
    C = _pinv(sys.F[np.ix_(cols, cols)])
    return np.asarray(C[ns:, ns:], dtype=np.float64)


def check(
    p: solver.Problem, result: solver.BatchResult, absolute: bool, a0: float, c0: float, per_db: float = 1.0
) -> Check:
    """The data-only estimate at this solve (one profile Gauss-Newton step from the handed
    ``a0``, ``c0``) and its test. Anchor-free, c is profiled out with the scale: only a is tested.
    ``per_db``: c's units per dB."""
    sys = _system(p, result)
    ns = sys.n_state
    cols = list(range(ns + 2))
    C = _pinv(sys.F[np.ix_(cols, cols)])
    step = C @ sys.g[cols]
    cov = C[ns:, ns:]
    if absolute:
        delta = step[ns:]
        stat = float(delta @ np.linalg.solve(cov, delta)) if np.all(np.isfinite(cov)) else 0.0
        a_std, c_std = float(math.sqrt(max(cov[0, 0], 0.0))), float(math.sqrt(max(cov[1, 1], 0.0)))
        material = abs(delta[0]) > CHECK_A_REL * abs(a0) or abs(delta[1]) > CHECK_C_DB * per_db
        return Check(
            a=a0 + float(delta[0]),
            a_std=a_std,
            c=c0 + float(delta[1]),
            c_std=c_std,
            statistic=stat,
            dof=2,
            contradicts=bool(material and stat > CHECK_CHI2[2]),
        )
    da = float(step[ns])
    var = float(cov[0, 0])
    a_std = math.sqrt(var) if var > 0.0 else math.inf
    stat = da * da / var if var > 0.0 else 0.0
    material = abs(da) > CHECK_A_REL * abs(a0)
    determined = a_std <= AUTO_STD_RATIO * PRIOR_A_REL * abs(a0)
    return Check(
        a=a0 + da,
        a_std=a_std,
        c=None,
        c_std=None,
        statistic=stat,
        dof=1,
        contradicts=bool(determined and material and stat > CHECK_CHI2[1]),
    )


def refine(
    p: solver.Problem,
    result: solver.BatchResult,
    *,
    absolute: bool,
    mode: Calibrate,
    max_iterations: int,
    a0: float,
    c0: float,
    per_db: float = 1.0,
    again: Refinement | None = None,
) -> tuple[solver.Problem, solver.BatchResult, Refinement]:
    """Self-calibration of ``p``'s channel (``a0``, ``c0``: the handed calibration's global values,
    the prior's centre) from the solve ``result``; returns the problem and solve at the refined
    calibration (or the given ones) and what was done. ``again``: a refinement already applied to
    ``p``'s channel (the same parameters are refined on, the prior still centred on the handed).
    ``per_db``: the calibration's units per dB (1 for dBm, 6.65 for CC1000 ADC counts), so that the
    prior and the thresholds on c, given in dB, hold in any unit."""
    if again is not None and again.refined:
        kept = ["ac".index(k) for k in again.refined]
        return _iterate(
            p, result, kept, mode, max_iterations, a0, c0, per_db, again.check, (again.da, again.dc)
        )
    n = p.n_nodes
    if mode == "off" or p.domain != "rss":
        why = "off" if mode == "off" else "the solver is not in the RSS domain"
        chk = check(p, result, absolute, a0, c0, per_db) if p.domain == "rss" and n <= LIMIT_NODES else None
        return p, result, Refinement(a0, c0, 0.0, 0.0, None, None, (), 0, chk, why, per_db)
    if n > LIMIT_NODES:
        why = f"not refined: more than {LIMIT_NODES} sensors"
        return p, result, Refinement(a0, c0, 0.0, 0.0, None, None, (), 0, None, why, per_db)
    chk = check(p, result, absolute, a0, c0, per_db)
    prior_a = PRIOR_A_REL * abs(a0)
    sys = _system(p, result)
    cov = _marginal(sys, (0, 1))
    data_a = math.sqrt(cov[0, 0]) if cov[0, 0] > 0 else math.inf
    data_c = math.sqrt(cov[1, 1]) if absolute and cov[1, 1] > 0 else math.inf
    free: list[int] = []
    if mode == "on" or data_a <= AUTO_STD_RATIO * prior_a:
        free.append(0)
    if absolute and (mode == "on" or data_c <= AUTO_STD_RATIO * PRIOR_C_DB * per_db):
        free.append(1)
    if not free:
        why = f"not determined by the data: a's data std {data_a:.2g} against the prior's {prior_a:.2g}"
        if not absolute:
            why += " (anchor-free: c is not identifiable)"
        return p, result, Refinement(a0, c0, 0.0, 0.0, None, None, (), 0, chk, why, per_db)
    return _iterate(p, result, free, mode, max_iterations, a0, c0, per_db, chk, (0.0, 0.0))


def _iterate(
    p: solver.Problem,
    result: solver.BatchResult,
    free: list[int],
    mode: Calibrate,
    max_iterations: int,
    a0: float,
    c0: float,
    per_db: float,
    chk: Check | None,
    applied: tuple[float, float],
) -> tuple[solver.Problem, solver.BatchResult, Refinement]:
    """Profile Gauss-Newton steps on ``free`` with the prior, each followed by a warm re-solve."""
    prior_a = PRIOR_A_REL * abs(a0)
    prior_c = PRIOR_C_DB * per_db
    prior_var = np.array([prior_a**2, prior_c**2])[free]
    da, dc = applied
    base = shifted(p.channel, -da, -dc)
    cur_p, cur_r = p, result
    rounds = 0
    cov_f = np.zeros((len(free), len(free)))
    while rounds < ROUNDS:
        rounds += 1
        sys = _system(cur_p, cur_r)
        ns = sys.n_state
        cols = list(range(ns)) + [ns + k for k in free]
        F = sys.F[np.ix_(cols, cols)].copy()
        g = sys.g[cols].copy()
        theta = np.array([da, dc])[free]
        F[ns:, ns:] += np.diag(1.0 / prior_var)
        g[ns:] -= theta / prior_var
        C = _pinv(F)
        step = C @ g
        cov_f = C[ns:, ns:]
        delta = np.zeros(2)
        delta[free] = step[ns:]
        # A step beyond the prior's 2 std is cut back (a profile step far from the optimum).
        limit = np.array([2.0 * prior_a, 2.0 * prior_c])
        delta = np.clip(delta, -limit, limit)
        da += float(delta[0])
        dc += float(delta[1])
        cur_p = replace(p, channel=shifted(base, da, dc))
        cur_r = solver.levenberg_marquardt(
            cur_p, cur_r.positions, max_iterations=max_iterations, state=solver.result_state(cur_p, cur_r)
        )
        if abs(delta[0]) < TOL_A_REL * abs(a0) and abs(delta[1]) < TOL_C_DB * per_db:
            break
    stds = np.full(2, np.nan)
    stds[free] = np.sqrt(np.maximum(np.diag(cov_f), 0.0))
    ref = Refinement(
        a0,
        c0,
        da,
        dc,
        float(stds[0]) if 0 in free else None,
        float(stds[1]) if 1 in free else None,
        tuple("ac"[k] for k in free),
        rounds,
        chk,
        "on" if mode == "on" else "determined by the data",
        per_db,
    )
    return cur_p, cur_r, ref
