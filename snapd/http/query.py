"""The paper's SNAP queries on estimated positions, each with its uncertainty.

Each sensor's position is taken as Gaussian, N(x_i, P_i), with the 2x2 covariance that the
positions carry (in their frame). Distances get a first-order standard deviation,
``sd(d) = sqrt(u' S u)`` with ``u`` the unit vector along the distance and ``S`` the covariance of
the difference (``P_a + P_b`` for two sensors: the published covariances are marginals, so the
cross-covariance of two estimates is unknown and taken as zero). Membership of a disc or a
rectangle comes with the probability of being inside, integrated from the full 2-D Gaussian
(not linearized). Sensors that are not localizable are left out and listed as ``excluded``.
No asyncio, no I/O: pure functions of ``snapd.domain.Positions``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from snapd.domain import Cov2, NodePosition, Positions

# Gauss-Legendre nodes on [-1, 1]: exact for polynomials of degree < 128, and the integrands below
# are smooth in the standardized variable over at most 16 standard deviations.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(64)
_SPAN_SD = 8.0  # beyond 8 sd the normal density is below 1e-15: nothing left to integrate


class UnknownSensor(LookupError):
    """A query named a sensor the positions do not have (or one that is not localizable)."""


@dataclass(frozen=True, slots=True)
class Hit:
    """A sensor in a query's answer."""

    id: int
    x: float
    y: float
    distance: float  # from the query point, metres (0 for a region)
    distance_sd: float  # its first-order standard deviation, metres
    p_inside: float | None = None  # probability of being inside the disc or rectangle


@dataclass(frozen=True, slots=True)
class Answer:
    hits: tuple[Hit, ...]
    excluded: tuple[int, ...]  # sensors left out: not localizable


def _sd_along(cov: Cov2, dx: float, dy: float) -> float:
    """sd of |d| for a displacement (dx, dy) with covariance cov; the largest sd at d = 0."""
    (sxx, sxy), (_, syy) = cov
    d = math.hypot(dx, dy)
    if d == 0.0:
        # The gradient of |d| is undefined here; the direction of largest spread bounds it.
        half_trace = (sxx + syy) / 2.0
        return math.sqrt(max(half_trace + math.hypot((sxx - syy) / 2.0, sxy), 0.0))
    ux, uy = dx / d, dy / d
    # var(d) = u' S u
    return math.sqrt(max(ux * ux * sxx + 2.0 * ux * uy * sxy + uy * uy * syy, 0.0))


def _add(a: Cov2, b: Cov2) -> Cov2:
    return ((a[0][0] + b[0][0], a[0][1] + b[0][1]), (a[1][0] + b[1][0], a[1][1] + b[1][1]))


def _phi(z: np.ndarray) -> np.ndarray:
    """Standard normal CDF, elementwise."""
    return np.asarray(ndtr(z), dtype=np.float64)


def probability_inside(
    node: NodePosition,
    x_lo: float,
    x_hi: float,
    y_bounds: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
) -> float:
    """P(x_lo <= X <= x_hi and lo(X) <= Y <= hi(X)) for (X, Y) ~ N((x, y), cov).

    Integrates the X marginal times the conditional probability of Y (exact for a Gaussian),
    with Gauss-Legendre in the standardized variable so that a small variance is no harder than
    a large one. Degenerate covariances (sensor 1 in the relative frame) reduce to indicators.
    """
    (sxx, sxy), (_, syy) = node.cov
    sx = math.sqrt(max(sxx, 0.0))
    sy = math.sqrt(max(syy, 0.0))

    def y_prob(xs: np.ndarray, mean_y: np.ndarray, sd_y: float) -> np.ndarray:
        lo, hi = y_bounds(xs)
        inside_x = (xs >= x_lo) & (xs <= x_hi) & (hi >= lo)
        if sd_y <= 0.0:
            return np.where(inside_x & (mean_y >= lo) & (mean_y <= hi), 1.0, 0.0)
        return np.where(inside_x, np.clip(_phi((hi - mean_y) / sd_y) - _phi((lo - mean_y) / sd_y), 0, 1), 0.0)

    # A tiny sd turns a bound into +-inf, which the normal CDF maps to exactly 0 or 1: the
    # overflow is the right answer, not an error.
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        return _integrate(node, x_lo, x_hi, sx, sy, sxy, y_prob)


def _integrate(
    node: NodePosition,
    x_lo: float,
    x_hi: float,
    sx: float,
    sy: float,
    sxy: float,
    y_prob: Callable[[np.ndarray, np.ndarray, float], np.ndarray],
) -> float:
    if sx <= 0.0:
        return float(y_prob(np.array([node.x]), np.array([node.y]), sy)[0])
    rho = 0.0 if sy <= 0.0 else max(-1.0, min(1.0, sxy / (sx * sy)))
    u_lo = max(-_SPAN_SD, (x_lo - node.x) / sx)
    u_hi = min(_SPAN_SD, (x_hi - node.x) / sx)
    if u_hi <= u_lo:
        return 0.0
    u = 0.5 * (u_hi - u_lo) * _GL_X + 0.5 * (u_hi + u_lo)
    weights = 0.5 * (u_hi - u_lo) * _GL_W
    xs = node.x + sx * u
    # Y | X = x  ~  N(y + rho sy u, sy^2 (1 - rho^2))
    mean_y = node.y + rho * sy * u
    sd_y = sy * math.sqrt(max(1.0 - rho * rho, 0.0))
    density = np.exp(-0.5 * u * u) / math.sqrt(2.0 * math.pi)
    total = float(np.sum(weights * density * y_prob(xs, mean_y, sd_y)))
    return min(max(total, 0.0), 1.0)


def _split(positions: Positions) -> tuple[list[NodePosition], tuple[int, ...]]:
    usable = [n for n in positions.nodes if n.localizable]
    excluded = tuple(sorted(n.id for n in positions.nodes if not n.localizable))
    return usable, excluded


def _hit(node: NodePosition, x: float, y: float, p_inside: float | None = None) -> Hit:
    dx, dy = node.x - x, node.y - y
    return Hit(node.id, node.x, node.y, math.hypot(dx, dy), _sd_along(node.cov, dx, dy), p_inside)


def nearest(positions: Positions, x: float, y: float) -> Answer:
    """The localizable sensor whose estimate is nearest (x, y); no hit if there is none."""
    usable, excluded = _split(positions)
    if not usable:
        return Answer((), excluded)
    best = min(usable, key=lambda n: (math.hypot(n.x - x, n.y - y), n.id))
    return Answer((_hit(best, x, y),), excluded)


def within(positions: Positions, x: float, y: float, r: float) -> Answer:
    """Sensors whose estimate lies within ``r`` metres of (x, y), nearest first."""
    usable, excluded = _split(positions)

    def disc(xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        half = np.sqrt(np.clip(r * r - (xs - x) ** 2, 0.0, None))
        return y - half, y + half

    hits = [
        _hit(n, x, y, probability_inside(n, x - r, x + r, disc))
        for n in usable
        if math.hypot(n.x - x, n.y - y) <= r
    ]
    return Answer(tuple(sorted(hits, key=lambda h: (h.distance, h.id))), excluded)


def region(positions: Positions, xmin: float, ymin: float, xmax: float, ymax: float) -> Answer:
    """Sensors whose estimate lies inside the rectangle, by id; ``distance`` is from its centre."""
    usable, excluded = _split(positions)
    cx, cy = (xmin + xmax) / 2.0, (ymin + ymax) / 2.0

    def band(xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.full_like(xs, ymin), np.full_like(xs, ymax)

    hits = [
        _hit(n, cx, cy, probability_inside(n, xmin, xmax, band))
        for n in usable
        if xmin <= n.x <= xmax and ymin <= n.y <= ymax
    ]
    return Answer(tuple(sorted(hits, key=lambda h: h.id)), excluded)


@dataclass(frozen=True, slots=True)
class Distance:
    a: int
    b: int
    distance: float
    distance_sd: float


def distance(positions: Positions, a: int, b: int) -> Distance:
    """The distance between sensors a and b with its first-order sd; UnknownSensor otherwise."""
    by_id = {n.id: n for n in positions.nodes}
    for node_id in (a, b):
        if node_id not in by_id:
            raise UnknownSensor(f"sensor {node_id} has no position")
        if not by_id[node_id].localizable:
            raise UnknownSensor(f"sensor {node_id} is not localizable ({', '.join(by_id[node_id].flags)})")
    if a == b:
        return Distance(a, b, 0.0, 0.0)  # one estimate against itself: no uncertainty at all
    na, nb = by_id[a], by_id[b]
    dx, dy = nb.x - na.x, nb.y - na.y
    return Distance(a, b, math.hypot(dx, dy), _sd_along(_add(na.cov, nb.cov), dx, dy))
