"""Localization rounds over the relay: the plan and its vocabulary (``plan``), the engine that runs
one round - discovery, configuration, each sensor active in turn (``engine``) - its bookkeeping
(``tally``), and the daemon's discovery task (``discovery``)."""

from snapd.rounds.discovery import DiscoveryTask, node_info
from snapd.rounds.engine import Rotation
from snapd.rounds.plan import LinkWatch, Phase, RotationSettings, RoundPlan

__all__ = ["DiscoveryTask", "LinkWatch", "Phase", "Rotation", "RotationSettings", "RoundPlan", "node_info"]
