"""A request body's JSON, parsed within limits: how deep it nests and how many values it holds
are counted on the raw bytes before the parser sees them (Python's parser recurses: a body nested
100,000 deep ended in a RecursionError and a 500; a wide one costs its memory before any check).

The limits are far above any body the API takes (the deepest, a calibration, nests 3 deep; the
widest, a calibration with an entry for every possible sensor id, holds 327,670 values) and far
below what hurts (a body is at most ``http.max_body_bytes`` anyway).
"""

from __future__ import annotations

import json
import re
from typing import Any

MAX_DEPTH = 32
"""Arrays and objects nested in one another, at most."""
MAX_VALUES = 400_000
"""Values in one body (array elements and object members), at most."""

# A JSON string, escapes included, in the unrolled form (no backtracking per character).
_STRING = re.compile(rb'"[^"\\]*(?:\\.[^"\\]*)*"')
_BRACKET = re.compile(rb"[][{}]")
_OPENERS = frozenset(b"[{")


class BodyLimit(ValueError):
    """The body is beyond a limit; the message names the limit."""


def check_limits(raw: bytes, *, max_depth: int = MAX_DEPTH, max_values: int = MAX_VALUES) -> None:
    """Raises BodyLimit when ``raw`` nests deeper than ``max_depth`` or holds more than
    ``max_values`` values. Brackets and commas inside strings do not count."""
    bare = _STRING.sub(b'""', raw)
    # A value is followed by a comma or ends its container, so commas + containers bound the
    # number of values from above (by the number of empty containers).
    opened = bare.count(b"[") + bare.count(b"{")
    values = bare.count(b",") + opened
    if values > max_values:
        raise BodyLimit(f"the body holds about {values} JSON values; at most {max_values} are read")
    if opened <= max_depth:
        return  # cannot nest deeper than the containers it has
    depth = 0
    for match in _BRACKET.finditer(bare):
        if match.group()[0] in _OPENERS:
            depth += 1
            if depth > max_depth:
                raise BodyLimit(f"the body nests deeper than {max_depth} levels of arrays and objects")
        else:
            depth -= 1


def parse_json(raw: bytes) -> Any:
    """The JSON value of ``raw``: BodyLimit past a limit, ValueError (UnicodeDecodeError,
    json.JSONDecodeError) for what is not UTF-8 JSON."""
    check_limits(raw)
    return json.loads(raw.decode("utf-8"))
