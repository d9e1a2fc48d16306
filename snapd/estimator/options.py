"""How ``locate`` solves: ``LocateOptions`` and the choices of each of its fields."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from snapd.estimator.model import MeasurementError
from snapd.estimator.offsets import OFFSET_SIGMA_DB
from snapd.estimator.robust import HUBER_K

Start = Literal["auto", "trilateration", "mds", "mds-map", "smacof", "multi"]
Solver = Literal["ml", "ranges", "gauss-newton"]
Bidirectional = Literal["average", "merge", "separate"]
Frame = Literal["auto", "relative", "absolute"]
Offsets = Literal["auto", "on", "off"]
Shadowing = Literal["auto", "uniform", "distance", "power"]
Calibrate = Literal["auto", "on", "off"]
ExcessLossMode = Literal["auto", "on", "off"]
Debias = Literal["scale", "off"]
Optima = Literal["best", "mean"]
Blend = Literal["auto", "off"]

START_CHOICES: tuple[Start, ...] = ("auto", "trilateration", "mds", "mds-map", "smacof", "multi")
SOLVER_CHOICES: tuple[Solver, ...] = ("ml", "ranges", "gauss-newton")
BIDIRECTIONAL_CHOICES: tuple[Bidirectional, ...] = ("average", "merge", "separate")
FRAME_CHOICES: tuple[Frame, ...] = ("auto", "relative", "absolute")
OFFSET_CHOICES: tuple[Offsets, ...] = ("auto", "on", "off")
SHADOWING_CHOICES: tuple[Shadowing, ...] = ("auto", "uniform", "distance", "power")
CALIBRATE_CHOICES: tuple[Calibrate, ...] = ("auto", "on", "off")
EXCESS_LOSS_CHOICES: tuple[ExcessLossMode, ...] = ("auto", "on", "off")
DEBIAS_CHOICES: tuple[Debias, ...] = ("scale", "off")
OPTIMA_CHOICES: tuple[Optima, ...] = ("best", "mean")
BLEND_CHOICES: tuple[Blend, ...] = ("auto", "off")


@dataclass(frozen=True, slots=True)
class LocateOptions:
    """How ``locate`` solves. Defaults are snapd's choices; every paper method is selectable.

    Attributes
    ----------
    start : "auto" (multi-start: MDS or MDS-MAP, refined by SMACOF, keep the best likelihood),
        "trilateration" (the paper's eq. 2-3), "mds" (classical; shortest paths if incomplete),
        "mds-map" (shortest paths, landmarks for large networks), "smacof" (MDS-MAP then SMACOF),
        "multi" (same as auto with more starts)
    solver : "ml" (maximum likelihood in the RSS domain, robust, offsets), "ranges" (distances
        with std proportional to distance), "gauss-newton" (the paper's eq. 10: ranges, equal
        weights, undamped)
    bidirectional : the paper's three modes for A->B and B->A: "average" (one mean per pair),
        "merge" (one pool of samples per pair), "separate" (each direction its own measurement)
    frame : "auto" (absolute with >= 3 anchors, else relative), "relative", "absolute"
    offsets : per-node transmit/receive offsets: "auto" (when the network is redundant enough),
        "on", "off"
    offset_sigma_db : std of the (robust) zero-mean prior on each offset; with offsets "auto"
        the batch solve first judges the offsets under the smaller spread that the pairs' two
        directions measure, when they measure one (``offsets.measured_sigma``, ``offsets.consistent``)
    shadowing : the static shadowing std per link (solver "ml"; ``snapd.estimator.shadowing``):
        "uniform" (the paper's: one std for every link), "distance" (a power law of the link's
        fitted distance, slope estimated from the residuals), "auto" ("distance" when a
        likelihood-ratio test says the slope explains the residuals, else "uniform"), "power"
        (a power law of the link's measured range, i.e. of its received power, kept by the same
        test: better on Patwari's office, biased where the std depends on the true distance)
    calibrate : self-calibration of eq. 1's a and c with the positions, the handed calibration
        as a Gaussian prior (``batch.selfcal``): "auto" (a, and with anchors c, when the data
        determine them: their data-only std at most half the prior's), "on" (always; anchor-free
        only a), "off" (the default: the handed calibration as it is; its check still warns in
        ``info["warnings"]`` when the data contradict it). "off" by default because "auto" lost
        where the handed calibration was right (docs/benchmarks.md, "Self-calibration")
    excess_loss : the excess-loss mixture for links blocked by walls (solver "ml";
        ``snapd.estimator.excess``): each link line of sight (Huber) or blocked (an exponential
        excess loss on top), the share of blocked links and the excess's scale estimated from the
        residuals; "auto" (when a likelihood-ratio test says the mixture explains the residuals,
        else Huber's loss alone), "on" (always estimated and used), "off" (Huber's loss alone)
    optima : "best" (the lowest cost the starts and local moves found: maximum likelihood) or
        "mean" (``batch.mixture``: the posterior mean over the distinct optima found, each
        weighted by its Laplace mass ``exp(-cost) det(H)^(-1/2)``, anchor-free aligned onto the
        best with reflection; the covariance is the mixture's). "best" by default: "mean" lowers
        the mean squared error where the model holds, but it puts a sensor between two places
        it is not at and lost where the model misfits (docs/benchmarks.md, "Issue 12 items 2
        and 4: the posterior mean over near-equal optima")
    blend : with solver "ml" in the absolute frame (>= 3 anchors), "auto" reports each moved node
        at the midpoint of the ml solve and the "ranges" solve (``batch.blend``: the two lean
        opposite ways where the channel departs from the model; docs/benchmarks.md, "Issue 12 item
        4: the midpoint of two solves with anchors"); "off" the ml solve alone. Anchor-free the ml
        solve is always kept alone
    huber_k : Huber threshold on whitened residuals; None for plain least squares
    anchor_sigma_m : std of the anchor priors (anchors are priors in the solve, not a transform)
    first_readings : use the mean of only the first k readings of each link for the start (the
        paper uses 5); None for all readings
    covariance : compute per-node covariances, ellipses and bounds (costly above ~2000 nodes)
    max_iterations : cap on Levenberg-Marquardt iterations per start
    seed : seed of the randomized parts (landmark choice, extra starts)
    """

    start: Start = "auto"
    solver: Solver = "ml"
    bidirectional: Bidirectional = "average"
    frame: Frame = "auto"
    offsets: Offsets = "auto"
    shadowing: Shadowing = "auto"
    calibrate: Calibrate = "off"
    excess_loss: ExcessLossMode = "auto"
    debias: Debias = "off"
    optima: Optima = "best"
    blend: Blend = "auto"
    offset_sigma_db: float = OFFSET_SIGMA_DB
    huber_k: float | None = HUBER_K
    anchor_sigma_m: float = 0.01
    first_readings: int | None = None
    covariance: bool = True
    max_iterations: int = 200
    seed: int = 0

    def __post_init__(self) -> None:
        checks: list[tuple[str, object, tuple[object, ...]]] = [
            ("start", self.start, START_CHOICES),
            ("solver", self.solver, SOLVER_CHOICES),
            ("bidirectional", self.bidirectional, BIDIRECTIONAL_CHOICES),
            ("frame", self.frame, FRAME_CHOICES),
            ("offsets", self.offsets, OFFSET_CHOICES),
            ("shadowing", self.shadowing, SHADOWING_CHOICES),
            ("calibrate", self.calibrate, CALIBRATE_CHOICES),
            ("excess_loss", self.excess_loss, EXCESS_LOSS_CHOICES),
            ("debias", self.debias, DEBIAS_CHOICES),
            ("optima", self.optima, OPTIMA_CHOICES),
            ("blend", self.blend, BLEND_CHOICES),
        ]
        for name, value, choices in checks:
            if value not in choices:
                raise MeasurementError(f"{name} {value!r} is not one of {', '.join(map(str, choices))}")
        if not self.offset_sigma_db > 0.0:
            raise MeasurementError("offset_sigma_db must be positive")
        if self.huber_k is not None and not self.huber_k > 0.0:
            raise MeasurementError("huber_k must be positive (or None)")
        if not self.anchor_sigma_m > 0.0:
            raise MeasurementError("anchor_sigma_m must be positive")
        if self.first_readings is not None and self.first_readings < 1:
            raise MeasurementError("first_readings must be at least 1")
        if self.max_iterations < 1:
            raise MeasurementError("max_iterations must be at least 1")
