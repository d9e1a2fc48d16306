"""What the daemon starts from: the serial URL, the round engine's settings, the calibration and
anchors in use (and where they came from), and the checks on those that the API replaces."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

from snapd.config import EstimatorSettings, Settings
from snapd.domain import Anchor, CalibrationOrigin, CalibrationSource
from snapd.errors import InputFileError
from snapd.estimator import Calibration
from snapd.formats import NODE_ID_MAX, anchor_problem, read_anchors_csv, read_calibration_toml
from snapd.rounds import RotationSettings
from snapd.sim import Scenario
from snapd.store import AsyncStore, Store

DEFAULT_SIM_URL = "sim://paper-exp1"

log = logging.getLogger(__name__)


def rotation_settings(s: Settings, time_scale: float = 1.0) -> RotationSettings:
    """The round engine's settings from the configuration; ``time_scale``: the sensors' clock
    against ours (a simulator's), which shortens the computed sweep deadlines."""
    return RotationSettings(
        tx_power=s.round.tx_power,
        channel=s.round.channel,
        poll_interval_ms=s.round.poll_interval_ms,
        reply_timeout_ms=s.round.reply_timeout_ms,
        discover_window_s=s.discovery.listen_s,
        discover_backoff_ms=s.discovery.backoff_ms,
        configure_window_s=s.relay.broadcast_window_s,
        ack_timeout_s=s.relay.answer_timeout_s,
        done_margin_s=s.round.active_done_margin_s,
        sweep_time_scale=1.0 / time_scale,
        max_retries=s.round.set_active_retries,
        max_busy_retries=s.round.busy_retries,
        link_wait_s=s.round.link_wait_s,
    )


def serial_url(settings: Settings) -> str:
    """The serial URL in use: the configured one, else the embedded simulated network."""
    return settings.serial.url or DEFAULT_SIM_URL


@dataclass(frozen=True, slots=True)
class Sources:
    """Where the calibration and the anchors in use came from (logged at start)."""

    calibration: CalibrationOrigin
    anchors: str


def fallback_calibration(
    s: EstimatorSettings, scenario: Scenario | None
) -> tuple[Calibration, CalibrationOrigin]:
    """The calibration used when none is stored: the file handed over, else the simulated
    scenario's, else the default model. Raises InputFileError for a bad file."""
    if s.calibration:
        return read_calibration_toml(s.calibration), CalibrationOrigin(
            CalibrationSource.HANDED, s.calibration
        )
    if scenario is not None:
        return scenario.calibration, CalibrationOrigin(CalibrationSource.SCENARIO, scenario.name)
    return Calibration(), CalibrationOrigin(CalibrationSource.DEFAULT)


async def estimator_inputs(
    s: EstimatorSettings, store: AsyncStore, scenario: Scenario | None
) -> tuple[Calibration, dict[int, tuple[float, float]], Sources]:
    """Calibration: the file handed over, else the stored one, else the simulated scenario's,
    else the default model. Anchors: the file, else the stored ones, else none (relative frame).
    Raises InputFileError for a bad file; a stored calibration or anchors that no longer pass the
    checks (stored by an older snapd) are left unused, with a warning."""
    stored: Calibration | None = None
    if not s.calibration:
        try:
            stored = await store.call(Store.get_calibration)
        except InputFileError as err:
            log.warning("the stored calibration is not used: %s (PUT or DELETE /api/v1/calibration)", err)
    if stored is not None:
        calibration, origin = stored, CalibrationOrigin(CalibrationSource.STORED)
    else:
        calibration, origin = fallback_calibration(s, scenario)
    if s.anchors:
        anchors = read_anchors_csv(s.anchors)
        anchor_source = s.anchors
    else:
        stored_anchors = await store.call(Store.get_anchors)
        anchors = {a.id: (a.x, a.y) for a in stored_anchors or []}
        problem = anchors_problem(stored_anchors or [])
        if problem is not None:
            log.warning("the stored anchors are not used: %s (PUT or DELETE /api/v1/anchors)", problem)
            anchors = {}
        anchor_source = "stored" if anchors else "none (relative frame)"
    return calibration, anchors, Sources(origin, anchor_source)


def anchors_problem(anchors: Sequence[Anchor]) -> str | None:
    """What makes a set of anchors unusable (None if nothing): ids once each and in range, then
    ``formats.anchor_problem`` (distinct positions; none, or 3 or more not on one line)."""
    ids = [a.id for a in anchors]
    if len(set(ids)) != len(ids):
        return "a sensor id appears twice"
    if any(not 1 <= a.id <= NODE_ID_MAX for a in anchors):
        return f"sensor ids are in 1..{NODE_ID_MAX}"
    return anchor_problem({a.id: (a.x, a.y) for a in anchors})
