"""schemathesis hooks for the API run (``SCHEMATHESIS_HOOKS=benchmarks.reliability.st_hooks``):
one generated body in five is replaced by one nested 200 deep, one in ten by one holding 450,000
values (the daemon reads at most 32 levels and 400,000 values), so that "no 5xx, every answer
documented" is checked for deep and wide bodies too, on every operation that takes a body."""

from __future__ import annotations

import itertools
from typing import Any

import schemathesis

_drawn = itertools.count()
DEEP = 200  # under the JSON encoder's recursion limit, far over the daemon's 32
WIDE = 450_000


def _deep(levels: int) -> Any:
    value: Any = 0
    for _ in range(levels):
        value = [value]
    return value


@schemathesis.hook
def map_body(context: Any, body: Any) -> Any:
    k = next(_drawn)
    if k % 10 == 9:
        return [0] * WIDE
    if k % 5 == 3:
        return {"polls": _deep(DEEP)}
    return body
