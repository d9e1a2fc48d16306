"""Prometheus text exposition format 0.0.4, written out directly: it is a few lines, and the
daemon's counters already live in its parts (link, relay, rounds, estimator), so a client
library's registry would only duplicate them."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence

from snapd.domain import Metric

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
PREFIX = "snapd_"

_INVALID = re.compile(r"[^a-zA-Z0-9_]")


def metric_name(name: str) -> str:
    """``snapd_`` + the name with every character Prometheus does not allow turned into ``_``."""
    clean = _INVALID.sub("_", name)
    return PREFIX + clean


def _label_value(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _number(value: float) -> str:
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    if float(value).is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(float(value))


def render(metrics: Iterable[Metric]) -> str:
    """The exposition text: samples grouped by name, one HELP and TYPE line per name."""
    groups: dict[str, list[Metric]] = {}
    for metric in metrics:
        groups.setdefault(metric_name(metric.name), []).append(metric)
    lines: list[str] = []
    for name, samples in groups.items():
        first = samples[0]
        if first.help:
            help_text = first.help.replace("\\", "\\\\").replace("\n", "\\n")
            lines.append(f"# HELP {name} {help_text}")
        lines.append(f"# TYPE {name} {first.kind}")
        for sample in samples:
            labels = ",".join(
                f'{_INVALID.sub("_", key)}="{_label_value(str(val))}"'
                for key, val in sorted(sample.labels.items())
            )
            lines.append(
                f"{name}{{{labels}}} {_number(sample.value)}" if labels else f"{name} {_number(sample.value)}"
            )
    return "\n".join(lines) + "\n"


def parse(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """The samples of an exposition (for tests and the benchmark): {(name, labels): value}.

    Only what ``render`` writes is understood: no timestamps, no escaped quotes in labels.
    """
    out: dict[tuple[str, tuple[tuple[str, str], ...]], float] = {}
    sample = re.compile(r"^([a-zA-Z_:][a-zA-Z0-9_:]*)(?:\{(.*)\})? (\S+)$")
    for line in text.splitlines():
        if not line or line.startswith("#"):
            continue
        found = sample.match(line)
        if found is None:
            raise ValueError(f"not an exposition line: {line!r}")
        labels: Sequence[tuple[str, str]] = re.findall(
            r'([a-zA-Z_][a-zA-Z0-9_]*)="([^"]*)"', found.group(2) or ""
        )
        out[(found.group(1), tuple(labels))] = float(found.group(3))
    return out
