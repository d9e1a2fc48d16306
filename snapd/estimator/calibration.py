"""The paper's RSSI-to-distance model (eq. 1), ``s = a * log10(b * d) + c``, and its conversions.

Fitting it to samples at known positions is ``snapd.estimator.calibration_fit`` (it needs
``model.py``, which imports this module); packaged environment profiles are ``snapd.formats``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

Unit = Literal["dbm", "adc"]


@dataclass(frozen=True, slots=True)
class NodeCalibration:
    """Per-sensor corrections: a, b, c for readings measured BY this sensor, and its transmitter offset."""

    a: float | None = None
    b: float | None = None
    c: float | None = None
    tx_offset_db: float = 0.0


@dataclass(frozen=True, slots=True)
class ChannelCalibration:
    """Per-radio-channel intercept: ``c`` is the calibration's ``c`` for readings on this channel.

    Only ``c - Calibration.c`` matters: the estimator subtracts it from every reading on the channel
    (so from each channel's mean before the channels are combined), which brings every channel to
    the one model the rest of the calibration describes.
    """

    c: float


@dataclass(frozen=True, slots=True)
class Calibration:
    """The calibration TOML's content (docs/formats.md). With log10 and b = 1: a = -10 n_p, c = RSSI at 1 m.

    ``channels`` (by channel label) are per-channel intercepts; without an entry a channel's
    readings are taken as they are, and ``c`` describes each link's power-averaged mean over the
    channels it was measured on (docs/estimation.md, "Channels").
    """

    unit: Unit = "dbm"
    a: float = -23.0
    b: float = 1.0
    c: float = -37.7
    sigma_db: float = 3.9
    nodes: dict[int, NodeCalibration] = field(default_factory=dict)
    channels: dict[int, ChannelCalibration] = field(default_factory=dict)

    def channel_offset(self, channel: int | None) -> float:
        """How far readings on ``channel`` sit above this calibration's model: its ``c`` minus
        ``c`` (0 for a channel without an entry, or none recorded)."""
        if channel is None or not self.channels:
            return 0.0
        entry = self.channels.get(channel)
        return 0.0 if entry is None else entry.c - self.c

    @property
    def path_loss_exponent(self) -> float:
        return -self.a / 10.0

    def rssi_at(self, distance_m: float) -> float:
        """Expected RSSI at this distance (eq. 1)."""
        return self.a * math.log10(self.b * distance_m) + self.c


# The battery voltage at which an offset in ADC counts is read as dB (a fresh pair of AA cells):
# at 433 MHz one dB is 1024 / (3.0 V * 51.3 dB/V) = 6.65 counts, within 10 % from 2.7 to 3.3 V.
NOMINAL_BATTERY_MV = 3000.0


def units_per_db(unit: str, *, band_mhz: int = 433) -> float:
    """How much a reading in ``unit`` changes when the received power rises by 1 dB: 1 for dBm;
    for CC1000 ADC counts about -6.65 (the count falls as the power rises), at
    ``NOMINAL_BATTERY_MV``. An offset's prior, and its report in dB, are converted with it."""
    if unit == "dbm":
        return 1.0
    slope = 51.3 if band_mhz == 433 else 50.0
    return -1024.0 / (NOMINAL_BATTERY_MV / 1000.0 * slope)


def adc_to_dbm(adc: float, battery_mv: float, *, band_mhz: int = 433) -> float:
    """CC1000 ADC reading to dBm (docs/protocol.md section 5): V = Vbatt * ADC / 1024; dBm = k * V + m."""
    volts = battery_mv / 1000.0 * adc / 1024.0
    if band_mhz == 433:
        return -51.3 * volts - 49.2
    return -50.0 * volts - 45.5


def dbm_to_adc(dbm: float, battery_mv: float, *, band_mhz: int = 433) -> float:
    """Inverse of ``adc_to_dbm`` (not rounded; the 10-bit clamp is the caller's)."""
    slope, offset = (-51.3, -49.2) if band_mhz == 433 else (-50.0, -45.5)
    volts = (dbm - offset) / slope
    return volts * 1024.0 / (battery_mv / 1000.0)
