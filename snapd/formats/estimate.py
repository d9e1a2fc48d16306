"""The estimator's result as the domain's ``Positions``: everything it computed per sensor and per
frame, and each flag's reason in words. The one converter: the daemon's worker and
``snapd locate`` both call ``from_estimate`` (and then write with ``positions_to_dict``).

The estimator is imported for its types only (no numpy here)."""

from __future__ import annotations

import math
from dataclasses import replace
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any, Literal

from snapd.domain import (
    CalibrationOrigin,
    CalibrationSource,
    Ellipse,
    MirrorPlace,
    NodeOffsets,
    NodePosition,
    Positions,
)
from snapd.formats.calibration import calibration_to_dict
from snapd.formats.positions import finite_or_none

if TYPE_CHECKING:
    from snapd.estimator import Calibration
    from snapd.estimator import Ellipse as EstEllipse
    from snapd.estimator import MirrorPlace as EstMirror
    from snapd.estimator import NodePosition as EstNode
    from snapd.estimator import Positions as EstPositions

Stage = Literal["streaming", "final"]


def from_estimate(
    result: EstPositions,
    *,
    stage: Stage,
    calibration: Calibration,
    origin: CalibrationOrigin,
    round_id: int | None = None,
    updated_at: datetime | None = None,
) -> Positions:
    """The domain's positions of one solve (sensors in id order) with ``calibration``, which came
    from ``origin``; ``updated_at`` defaults to now. The scale is unknown when the default
    calibration placed the sensors in the relative frame (no anchors fixed the size)."""
    info = dict(result.info)
    reflection = info.get("reflection_p")
    scale_known = not (origin.source is CalibrationSource.DEFAULT and result.frame == "relative")
    values = calibration_to_dict(calibration)
    refined = info.get("calibration_refined")
    if isinstance(refined, dict) and refined.get("refined"):
        values, origin = _refined(values, refined, origin)
    return Positions(
        nodes=tuple(_node(n) for n in sorted(result.nodes, key=lambda n: n.id)),
        frame=result.frame,
        stage=stage,
        round=round_id,
        updated_at=updated_at or datetime.now(UTC),
        reflection_p=finite_or_none(float(reflection)) if isinstance(reflection, int | float) else None,
        scale_known=scale_known,
        calibration=values,
        calibration_origin=origin,
        info=info,
    )


def _refined(
    values: dict[str, Any], refined: dict[str, Any], origin: CalibrationOrigin
) -> tuple[dict[str, Any], CalibrationOrigin]:
    """The calibration the self-calibration ended at (source ``refined``, named after the prior's
    origin): its a and c (c at the calibration's b) with their std; per-sensor entries as handed
    (the refinement is one correction of every sensor's a and c, ``info.calibration_refined``)."""
    a = float(refined["a"])
    c_1m = float(refined["c"])
    b = float(values.get("b", 1.0))
    out = {**values, "a": a, "c": c_1m - a * math.log10(b)}
    for key in ("a_std", "c_std"):
        if refined.get(key) is not None:
            out[key] = float(refined[key])
    return out, CalibrationOrigin(CalibrationSource.REFINED, str(origin))


def _node(n: EstNode) -> NodePosition:
    offsets = None
    if n.offset_db is not None and math.isfinite(n.offset_db):
        offsets = NodeOffsets(
            total_db=float(n.offset_db),
            total_std_db=finite_or_none(n.offset_std_db),
            tx_db=finite_or_none(n.tx_offset_db),
            rx_db=finite_or_none(n.rx_offset_db),
            tx_std_db=finite_or_none(n.tx_offset_std_db),
            rx_std_db=finite_or_none(n.rx_offset_std_db),
        )
    ellipse = _ellipse(n.ellipse)
    node = NodePosition(
        id=n.id,
        x=float(n.x),
        y=float(n.y),
        cov=((float(n.cov[0][0]), float(n.cov[0][1])), (float(n.cov[1][0]), float(n.cov[1][1]))),
        localizable=n.localizable,
        flags=tuple(n.flags),
        links=int(n.links),
        ellipse=ellipse,
        crb_m=finite_or_none(n.crb_m),
        offsets=offsets,
        residual_rms=finite_or_none(n.residual_rms),
        mirror=_mirror(n.mirror),
    )
    return _with_reasons(node)


def _ellipse(e: EstEllipse | None) -> Ellipse | None:
    return None if e is None else Ellipse(e.major_m, e.minor_m, e.angle_deg)


def _mirror(m: EstMirror | None) -> MirrorPlace | None:
    """The node's second place (the frame's reflection uncertain), or None; never with a non-finite
    coordinate (the writer refuses those)."""
    if m is None or not (math.isfinite(m.x) and math.isfinite(m.y) and math.isfinite(m.p)):
        return None
    return MirrorPlace(
        x=float(m.x),
        y=float(m.y),
        cov=((float(m.cov[0][0]), float(m.cov[0][1])), (float(m.cov[1][0]), float(m.cov[1][1]))),
        p=float(m.p),
        ellipse=_ellipse(m.ellipse),
    )


def _with_reasons(node: NodePosition) -> NodePosition:
    if not node.flags:
        return node  # no reasons to give (most sensors of a large network: no copy each)
    return replace(node, reasons=tuple((flag, flag_reason(flag, node)) for flag in node.flags))


def _db(value: float) -> str:
    return f"{value:+.1f} dB"


def _std(value: float | None) -> str:
    return f" (std {value:.1f} dB)" if value is not None else ""


def flag_reason(flag: str, node: NodePosition) -> str:
    """Why ``flag`` was raised on ``node``, for people (the page's tooltips), with its figures."""
    links = node.links if node.links is not None else 0
    if flag == "no_links":
        return "no other sensor measured it, nor it any other: nothing places it"
    if flag == "too_few_links":
        return (
            f"{links} neighbour{'s' if links != 1 else ''} measured: a position in the plane needs at least 3"
        )
    if flag == "disconnected":
        return "its links do not join it to the sensors that fix the frame"
    if flag == "not_rigid":
        return "the network around it can bend, or its data leave a direction free: its position is not fixed"
    if flag == "flip_ambiguous":
        m = node.mirror
        own = "its mirror image across its neighbours fits the readings nearly as well"
        if m is not None:
            # The estimator's mirror place: the relative frame's reflection is uncertain (and
            # when the node is not localizable, its own flip across its neighbours as well).
            whole = (
                "the mirror image of the whole layout across the x axis fits the readings nearly as"
                f" well: p = {m.p:.2f} that it is at ({m.x:.2f}, {m.y:.2f}) m instead"
            )
            return whole if node.localizable else f"{own}; and {whole}"
        if node.localizable:
            return "the whole layout's mirror image across the x axis fits the readings nearly as well"
        return own
    if flag == "outlier":
        rms = f" (residual RMS {node.residual_rms:.1f} sigma)" if node.residual_rms is not None else ""
        return f"its readings disagree with the model more than chance allows{rms}"
    if flag == "biased":
        o = node.offsets
        if o is None:
            return "its radio reads consistently hot or cold"
        if o.tx_db is not None and o.rx_db is not None:
            return (
                f"its radio is off the calibration: transmits {_db(o.tx_db)}{_std(o.tx_std_db)}, "
                f"receives {_db(o.rx_db)}{_std(o.rx_std_db)}"
            )
        return f"its links read {_db(o.total_db)} off the calibration{_std(o.total_std_db)}"
    return f"flagged {flag.replace('_', ' ')}"
