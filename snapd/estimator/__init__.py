"""The estimator: calibration, starts, batch and recursive least squares, uncertainty.

A library that imports numpy and scipy only (never asyncio), usable on recorded data. Callers
outside the estimator import from here; the modules behind it may change.

- ``locate(measurements, calibration, anchors=..., options=LocateOptions(...)) -> Positions``: the
  batch solve (``batch/``)
- ``RecursiveEstimator(calibration, options=RecursiveOptions(...))``: positions after every
  report (``recursive/``)
- ``fit_calibration(samples, positions) -> CalibrationFit``: eq. 1's parameters from samples at
  known positions
"""

from snapd.estimator.api import locate
from snapd.estimator.calibration import (
    Calibration,
    ChannelCalibration,
    NodeCalibration,
    Unit,
    adc_to_dbm,
    dbm_to_adc,
    units_per_db,
)
from snapd.estimator.calibration_fit import CalibrationError, CalibrationFit, fit_calibration, fit_path_loss
from snapd.estimator.model import MeasurementError, Measurements, SampleLike
from snapd.estimator.options import (
    BIDIRECTIONAL_CHOICES,
    BLEND_CHOICES,
    CALIBRATE_CHOICES,
    DEBIAS_CHOICES,
    EXCESS_LOSS_CHOICES,
    FRAME_CHOICES,
    OFFSET_CHOICES,
    OPTIMA_CHOICES,
    SHADOWING_CHOICES,
    SOLVER_CHOICES,
    START_CHOICES,
    Bidirectional,
    Blend,
    Calibrate,
    Debias,
    ExcessLossMode,
    Frame,
    LocateOptions,
    Offsets,
    Optima,
    Shadowing,
    Solver,
    Start,
)
from snapd.estimator.recursive.estimator import RecursiveEstimator, RecursiveOptions
from snapd.estimator.results import Ellipse, MirrorPlace, NodePosition, Positions
from snapd.estimator.robust import HUBER_K

__all__ = [
    "BIDIRECTIONAL_CHOICES",
    "BLEND_CHOICES",
    "CALIBRATE_CHOICES",
    "DEBIAS_CHOICES",
    "EXCESS_LOSS_CHOICES",
    "FRAME_CHOICES",
    "HUBER_K",
    "OFFSET_CHOICES",
    "OPTIMA_CHOICES",
    "SHADOWING_CHOICES",
    "SOLVER_CHOICES",
    "START_CHOICES",
    "Bidirectional",
    "Blend",
    "Calibrate",
    "Calibration",
    "CalibrationError",
    "CalibrationFit",
    "ChannelCalibration",
    "Debias",
    "Ellipse",
    "ExcessLossMode",
    "Frame",
    "LocateOptions",
    "MeasurementError",
    "Measurements",
    "MirrorPlace",
    "NodeCalibration",
    "NodePosition",
    "Offsets",
    "Optima",
    "Positions",
    "RecursiveEstimator",
    "RecursiveOptions",
    "SampleLike",
    "Shadowing",
    "Solver",
    "Start",
    "Unit",
    "adc_to_dbm",
    "dbm_to_adc",
    "fit_calibration",
    "fit_path_loss",
    "locate",
    "units_per_db",
]
