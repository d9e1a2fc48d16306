"""What a solve returns: ``Positions`` (the positions JSON of docs/formats.md as a value) and its parts."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from snapd.domain import NodeFlag


@dataclass(frozen=True, slots=True)
class Ellipse:
    """The 95 % confidence ellipse: semi-axes in metres, ``angle_deg`` of the major axis from +x."""

    major_m: float
    minor_m: float
    angle_deg: float

    def to_json(self) -> dict[str, float]:
        return {"major_m": self.major_m, "minor_m": self.minor_m, "angle_deg": self.angle_deg}


@dataclass(frozen=True, slots=True)
class MirrorPlace:
    """A node's second place when the data do not fix the frame's reflection.

    In the relative frame the reflection rests on the sign of the third frame sensor's y; when
    that sign is uncertain the whole layout may be the mirror image across the x axis. Then each
    node off the axis has two places: its estimate, with probability ``1 - p``, and its mirror
    image ``(x, -y)`` with its covariance mirrored, with probability ``p`` (the frame's
    ``reflection_p``). The 95 % region is the union of the two ellipses.
    """

    x: float
    y: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    p: float
    ellipse: Ellipse | None = None

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "x": self.x,
            "y": self.y,
            "cov": [list(self.cov[0]), list(self.cov[1])],
            "p": self.p,
        }
        if self.ellipse is not None:
            out["ellipse"] = self.ellipse.to_json()
        return out


@dataclass(frozen=True, slots=True)
class NodePosition:
    """One sensor's estimate in the reported frame.

    ``cov`` is its 2x2 covariance in m² in that frame (zero for sensor 1 in the relative frame).
    ``localizable`` is False when the data cannot fix the position uniquely; ``flags``
    (``domain.NodeFlag``) say why or what else is wrong. ``crb_m`` is the relative Cramér-Rao bound of this node (RMS,
    after best alignment, or absolute with anchors) at the estimated layout; ``offset_db`` the
    estimated transmit + receive offset (dB, whatever the readings' unit), with ``tx_offset_db``
    and ``rx_offset_db`` apart when the directions were kept separate (always when they come from
    the offsets model solved for the ``biased`` flag alone: ``info["offsets_diagnostic"]``), and each one's std (``offset_std_db``,
    ``tx_offset_std_db``, ``rx_offset_std_db``: conditional on the positions and the other
    sensors' offsets, a lower bound); ``residual_rms`` the RMS of its links' whitened residuals;
    ``links`` its number of distinct neighbours. ``mirror`` is the node's second place
    when the frame's reflection is uncertain (``MirrorPlace``; the node is then flagged
    ``flip_ambiguous`` but stays localizable: it is at one of two known places), and
    ``reflection_p`` the probability that it is there rather than at ``x, y``.
    """

    id: int
    x: float
    y: float
    cov: tuple[tuple[float, float], tuple[float, float]]
    localizable: bool = True
    flags: tuple[NodeFlag, ...] = ()
    ellipse: Ellipse | None = None
    crb_m: float | None = None
    offset_db: float | None = None
    tx_offset_db: float | None = None
    rx_offset_db: float | None = None
    residual_rms: float | None = None
    links: int = 0
    offset_std_db: float | None = None
    tx_offset_std_db: float | None = None
    rx_offset_std_db: float | None = None
    mirror: MirrorPlace | None = None

    @property
    def reflection_p(self) -> float:
        """Probability that the node is at its mirror place (0 without one)."""
        return self.mirror.p if self.mirror is not None else 0.0

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "id": self.id,
            "x": self.x,
            "y": self.y,
            "cov": [list(self.cov[0]), list(self.cov[1])],
            "localizable": self.localizable,
            "flags": [str(f) for f in self.flags],
            "links": self.links,
        }
        if self.ellipse is not None:
            out["ellipse"] = self.ellipse.to_json()
        if self.crb_m is not None:
            out["crb_m"] = self.crb_m
        if self.offset_db is not None:
            out["offset_db"] = self.offset_db
        if self.tx_offset_db is not None:
            out["tx_offset_db"] = self.tx_offset_db
        if self.rx_offset_db is not None:
            out["rx_offset_db"] = self.rx_offset_db
        if self.residual_rms is not None:
            out["residual_rms"] = self.residual_rms
        if self.mirror is not None:
            out["mirror"] = self.mirror.to_json()
            out["reflection_p"] = self.mirror.p
        return out


@dataclass(frozen=True, slots=True)
class Positions:
    """The result of a solve: the positions JSON of docs/formats.md as a value.

    ``frame`` is "relative" (the paper's: the lowest id at the origin, the second lowest on +x,
    the third at y > 0) or "absolute" (the anchors' coordinates). ``info`` holds solve details
    (method, cost, iterations, outlier links, the network's bound) for the JSON's ``info`` key.
    """

    frame: Literal["relative", "absolute"]
    nodes: tuple[NodePosition, ...]
    stage: str = "final"
    info: Mapping[str, Any] = field(default_factory=dict)

    def by_id(self) -> dict[int, NodePosition]:
        return {n.id: n for n in self.nodes}

    def xy(self) -> dict[int, tuple[float, float]]:
        return {n.id: (n.x, n.y) for n in self.nodes}

    def to_json(self) -> dict[str, Any]:
        """The positions JSON (docs/formats.md); a non-finite number in ``info`` becomes null."""
        return {
            "frame": self.frame,
            "stage": self.stage,
            "nodes": [n.to_json() for n in self.nodes],
            "info": _finite(dict(self.info)),
        }


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
