"""``locate()``: the batch solve as one call (links, starts, the solve, then the report)."""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from snapd import collector
from snapd.domain import SampleColumns
from snapd.estimator.batch.pipeline import fit
from snapd.estimator.batch.report import build
from snapd.estimator.calibration import Calibration
from snapd.estimator.columns import measurements_from_columns
from snapd.estimator.model import Measurements, SampleLike
from snapd.estimator.options import LocateOptions
from snapd.estimator.results import Positions


def locate(
    measurements: Measurements | SampleColumns | Iterable[SampleLike],
    calibration: Calibration,
    *,
    anchors: Mapping[int, tuple[float, float]] | None = None,
    options: LocateOptions | None = None,
) -> Positions:
    """Positions of every sensor in ``measurements`` (batch solve).

    ``measurements`` is a ``Measurements``, samples as columns (``snapd.domain.SampleColumns``,
    what ``snapd locate`` reads; the same measurements as their samples give) or any iterable of
    sample objects (converted to the calibration's unit). ``anchors`` maps sensor ids to known
    positions (metres); with three or more, the frame is absolute and the anchors are priors in the solve. Raises
    ``MeasurementError`` (a ``UsageError``) naming what is wrong with the input.
    """
    opts = options if options is not None else LocateOptions()
    if isinstance(measurements, Measurements):
        meas = measurements
    else:
        # The repeat test keeps a key tuple per sample (285,000 at 10,000 sensors), which the cyclic
        # garbage collector would walk again and again as the set grows (1.25 -> 0.66 s there);
        # they hold no reference cycles, so it is paused while they are built.
        with collector.paused():
            if isinstance(measurements, SampleColumns):
                meas = measurements_from_columns(measurements, calibration)
            else:
                meas = Measurements.from_samples(measurements, calibration)
    return build(meas, fit(meas, calibration, anchors or {}, opts), opts)
