"""The faults a scenario can inject, one frozen dataclass each, and their parsing.

A ``[[faults]]`` entry names its ``kind`` and that kind's keys; anything else is an error that
names the file, the key and the problem.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from snapd.errors import InputFileError
from snapd.sim.tables import TableReader


@dataclass(frozen=True, slots=True)
class Biased:
    """The sensor's transmitter is ``tx_offset_db`` hotter (or colder) than its peers (the paper's sensor 5)."""

    node: int
    tx_offset_db: float


@dataclass(frozen=True, slots=True)
class Dead:
    """The sensor never answers anything, over the radio or the serial port."""

    node: int


@dataclass(frozen=True, slots=True)
class Dies:
    """The sensor stops at simulated time ``at_s`` (seconds since the simulator started)."""

    node: int
    at_s: float


@dataclass(frozen=True, slots=True)
class RadioLoss:
    """Extra loss on every radio frame (or only those to and from ``node``): a fraction ``prob``,
    in bursts of ``burst`` frames on average (a Gilbert-Elliott chain per link)."""

    prob: float
    burst: float = 1.0
    node: int | None = None


@dataclass(frozen=True, slots=True)
class LineNoise:
    """Noise on the serial line: garbage bytes between frames, frames with a corrupted byte."""

    garbage_per_s: float = 0.0
    garbage_bytes: int = 8
    corrupt_prob: float = 0.0
    """Chance that a frame to the host has one byte flipped (the host sees a bad CRC)."""
    corrupt_rx_prob: float = 0.0
    """Chance that a frame from the host is corrupted on its way (the relay drops it, no ACK)."""


@dataclass(frozen=True, slots=True)
class Duplicates:
    """Each frame to the host is sent twice with this probability (a lost radio ack's resend)."""

    prob: float


@dataclass(frozen=True, slots=True)
class Unplug:
    """The relay's serial port disappears at ``at_s`` and comes back ``for_s`` seconds later."""

    at_s: float
    for_s: float


Fault = Biased | Dead | Dies | RadioLoss | LineNoise | Duplicates | Unplug


def _biased(e: TableReader) -> Fault:
    return Biased(node=e.integer("node", lo=1), tx_offset_db=e.number("tx_offset_db", lo=-60.0, hi=60.0))


def _dead(e: TableReader) -> Fault:
    return Dead(node=e.integer("node", lo=1))


def _dies(e: TableReader) -> Fault:
    return Dies(node=e.integer("node", lo=1), at_s=e.number("at_s", lo=0.0))


def _radio_loss(e: TableReader) -> Fault:
    node = e.table.get("node")
    return RadioLoss(
        prob=e.number("prob", lo=0.0, hi=0.99),
        burst=e.number("burst", 1.0, lo=1.0),
        node=e.integer("node", lo=1) if node is not None else None,
    )


def _line_noise(e: TableReader) -> Fault:
    return LineNoise(
        garbage_per_s=e.number("garbage_per_s", 0.0, lo=0.0),
        garbage_bytes=e.integer("garbage_bytes", 8, lo=1),
        corrupt_prob=e.number("corrupt_prob", 0.0, lo=0.0, hi=1.0),
        corrupt_rx_prob=e.number("corrupt_rx_prob", 0.0, lo=0.0, hi=1.0),
    )


def _duplicates(e: TableReader) -> Fault:
    return Duplicates(prob=e.number("prob", lo=0.0, hi=1.0))


def _unplug(e: TableReader) -> Fault:
    return Unplug(at_s=e.number("at_s", lo=0.0), for_s=e.number("for_s", lo=0.0))


_KINDS: dict[str, tuple[set[str], Callable[[TableReader], Fault]]] = {
    "biased": ({"node", "tx_offset_db"}, _biased),
    "dead": ({"node"}, _dead),
    "dies": ({"node", "at_s"}, _dies),
    "radio_loss": ({"prob", "burst", "node"}, _radio_loss),
    "line_noise": ({"garbage_per_s", "garbage_bytes", "corrupt_prob", "corrupt_rx_prob"}, _line_noise),
    "duplicates": ({"prob"}, _duplicates),
    "unplug": ({"at_s", "for_s"}, _unplug),
}


def parse_faults(source: str, raw: Any) -> tuple[Fault, ...]:
    """The ``[[faults]]`` array of tables; raises InputFileError naming ``faults[k].key``."""
    if not isinstance(raw, list):
        raise InputFileError(source, "must be an array of tables ([[faults]])", field="faults")
    out: list[Fault] = []
    for k, table in enumerate(raw):
        if not isinstance(table, Mapping):
            raise InputFileError(source, "must be a table", field=f"faults[{k}]")
        kind = table.get("kind")
        if kind not in _KINDS:
            raise InputFileError(
                source, f"kind {kind!r} is not one of {', '.join(sorted(_KINDS))}", field=f"faults[{k}].kind"
            )
        allowed, build = _KINDS[kind]
        out.append(build(TableReader(source, f"faults[{k}]", table, allowed | {"kind"})))
    return tuple(out)
