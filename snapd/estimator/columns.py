"""``Measurements`` from samples as columns (``snapd.domain.SampleColumns``), by whole arrays.

The same measurements as ``Measurements.from_samples`` of the same samples, and the same
``MeasurementError`` for the same first bad sample: readings converted to the calibration's unit,
moved by their channel's offset, exact repeats (``repeat_key``) dropped and counted. The repeat
test is a sort of the key columns instead of a set of key tuples, and only the samples that need
a conversion or fail a check go one by one (through ``from_samples``' own code, for its words).
Columns outside what the arrays hold exactly (ids or counters beyond 2^53, a time that is not a
finite number) are handed to ``from_samples`` whole.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import numpy.typing as npt

from snapd.domain import SampleColumns
from snapd.estimator.calibration import Calibration
from snapd.estimator.model import MeasurementError, Measurements, _to_unit, _where, channel_offsets

EXACT = 2**53  # integers up to this are exact as float64 (the repeat key compares t with active)


class _Unusual(Exception):
    """Columns that ``from_samples`` takes one sample at a time."""


def measurements_from_columns(
    columns: SampleColumns, calibration: Calibration | None = None, *, nodes: Iterable[int] = ()
) -> Measurements:
    """``Measurements.from_samples(columns.samples(), calibration, nodes=nodes)``, by arrays."""
    try:
        return _from_columns(columns, calibration, nodes)
    except _Unusual:
        return Measurements.from_samples(columns.samples(), calibration, nodes=nodes)


def _ints(values: Sequence[int]) -> npt.NDArray[np.int64]:
    try:
        out = np.asarray(values, dtype=np.int64)
    except (OverflowError, TypeError, ValueError):
        raise _Unusual from None
    if out.shape != (len(values),) or (out.shape[0] and max(-int(out.min()), int(out.max())) >= EXACT):
        raise _Unusual
    return out


def _optional_ints(values: Sequence[int | None]) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.bool_]]:
    """(the values, 0 where None; where they are known)."""
    n = len(values)
    missing = values.count(None) if isinstance(values, list) else sum(v is None for v in values)
    if missing == n:
        return np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.bool_)
    if missing == 0:
        return _ints(values), np.ones(n, dtype=np.bool_)  # type: ignore[arg-type]
    known = np.fromiter((v is not None for v in values), dtype=np.bool_, count=n)
    return _ints([0 if v is None else v for v in values]), known


def _optional_floats(values: Sequence[float | None]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    n = len(values)
    missing = values.count(None) if isinstance(values, list) else sum(v is None for v in values)
    if missing == n:
        return np.zeros(n), np.zeros(n, dtype=np.bool_)
    known = np.fromiter((v is not None for v in values), dtype=np.bool_, count=n)
    try:
        out = np.asarray([0.0 if v is None else float(v) for v in values], dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _Unusual from None
    if not np.all(np.isfinite(out)):
        raise _Unusual  # a NaN is never equal to itself in a key tuple; leave it to from_samples
    return out, known


def _repeats(
    columns: SampleColumns,
    tx: npt.NDArray[np.int64],
    rx: npt.NDArray[np.int64],
    channel: npt.NDArray[np.int64],
) -> npt.NDArray[np.bool_]:
    """Where a sample repeats an earlier one by ``repeat_key``: (round, channel or None, active if
    known else t, tx, rx, seq), samples without seq never repeats. ``channel``: the labels, 0 where
    none (None and 0 alike: no channel)."""
    n = tx.shape[0]
    seq, has_seq = _optional_ints(columns.seq)
    repeat = np.zeros(n, dtype=np.bool_)
    if not has_seq.any():
        return repeat
    at = np.flatnonzero(has_seq)
    small = int(tx.max()) < 2**26 and int(rx.max()) < 2**26  # (tx, rx) as one int64
    pair = [tx[at] * 2**26 + rx[at]] if small else [tx[at], rx[at]]
    rnd, has_round = _optional_ints(columns.round)
    active, has_active = _optional_ints(columns.active)
    t, has_t = _optional_floats(columns.t)
    # The sweep: active when known, else t; an int and a float of the same value are one key.
    sweep = np.where(has_active, active.astype(np.float64), t) + 0.0  # -0.0 is 0.0
    has_sweep = has_active | has_t
    sweep_bits = np.where(has_sweep, sweep, 0.0).view(np.int64)
    keys = [
        *pair,
        seq[at],
        *(
            key
            for key in (
                has_round[at].astype(np.int64),
                rnd[at],
                channel[at],
                has_sweep[at].astype(np.int64),
                sweep_bits[at],
            )
            if key.shape[0] and int(key.min()) != int(key.max())  # a column the same everywhere
        ),
    ]
    # lexsort is stable: in a run of equal keys the first is the earliest sample, kept.
    order = np.lexsort(keys[::-1])
    same = np.ones(at.shape[0] - 1, dtype=np.bool_)
    for key in keys:
        s = key[order]
        same &= s[1:] == s[:-1]
    repeat[at[order[1:][same]]] = True
    return repeat


def _from_columns(
    columns: SampleColumns, calibration: Calibration | None, nodes: Iterable[int]
) -> Measurements:
    unit = calibration.unit if calibration is not None else "dbm"
    n = len(columns)
    tx, rx = _ints(columns.tx), _ints(columns.rx)
    try:
        rssi = np.asarray(columns.rssi, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise _Unusual from None
    if rssi.shape != (n,):
        raise _Unusual
    labels, _ = _optional_ints(columns.channel)
    repeat = _repeats(columns, tx, rx, labels)
    # Samples that from_samples would take one by one: another unit, a non-finite reading.
    named = {k: (k or "dbm").lower() for k in set(columns.kind)}
    in_unit = {k for k, v in named.items() if v == unit}
    if len(named) == 1:
        other = np.zeros(n, dtype=np.bool_) if in_unit else np.ones(n, dtype=np.bool_)
    else:
        other = np.fromiter((k not in in_unit for k in columns.kind), dtype=np.bool_, count=n)
    self_measured = np.flatnonzero(tx == rx)
    first_self = int(self_measured[0]) if self_measured.shape[0] else n
    values = rssi.copy()
    for k in map(int, np.flatnonzero((other | ~np.isfinite(rssi)) & ~repeat)):
        if k >= first_self:
            break  # from_samples stops at the sensor measuring itself first
        sample = columns.sample(k)
        values[k] = _to_unit(sample, unit, _where(k, sample))
    if first_self < n:
        sample = columns.sample(first_self)
        raise MeasurementError(f"{_where(first_self, sample)}: a sensor cannot measure itself")
    keep = ~repeat
    values, labels = values[keep], labels[keep]
    for label, offset in channel_offsets(calibration).items():
        values[labels == label] -= offset
    m = Measurements.from_arrays(tx[keep], rx[keep], values, unit=unit, nodes=nodes)
    # One channel (or none recorded) is the single-channel case: no channel array at all.
    several = np.unique(labels[labels > 0]).shape[0] > 1
    return Measurements(m.node_ids, m.tx, m.rx, m.rssi, unit, int(repeat.sum()), labels if several else None)
