"""Typed reads from one TOML table, naming ``file: field 'table.key'`` in every error."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from snapd.errors import InputFileError


class TableReader:
    """One table of a TOML document: unknown keys are errors; each read checks type and range."""

    def __init__(self, source: str, prefix: str, table: Any, allowed: set[str]) -> None:
        self.source = source
        self.prefix = prefix
        if not isinstance(table, Mapping):
            raise InputFileError(source, "must be a table", field=prefix)
        self.table: Mapping[str, Any] = table
        unknown = set(table) - allowed
        if unknown:
            raise InputFileError(source, f"unknown key(s) {', '.join(sorted(unknown))}", field=prefix)

    def fail(self, key: str, problem: str) -> InputFileError:
        return InputFileError(self.source, problem, field=f"{self.prefix}.{key}")

    def has(self, key: str) -> bool:
        return key in self.table

    def number(
        self, key: str, default: float | None = None, *, lo: float = -math.inf, hi: float = math.inf
    ) -> float:
        """A finite number in lo..hi; ``default`` None makes the key required."""
        value = self.table.get(key, default)
        if value is None:
            raise self.fail(key, "is required")
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.fail(key, f"must be a finite number, not {value!r}")
        if not lo <= value <= hi:
            raise self.fail(key, f"{value} is outside {lo}..{hi}")
        return float(value)

    def integer(self, key: str, default: int | None = None, *, lo: int = 0, hi: int = 2**31) -> int:
        """A whole number in lo..hi; ``default`` None makes the key required."""
        value = self.table.get(key, default)
        if value is None:
            raise self.fail(key, "is required")
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"must be a whole number, not {value!r}")
        if not lo <= value <= hi:
            raise self.fail(key, f"{value} is outside {lo}..{hi}")
        return value

    def string(self, key: str, default: str, choices: tuple[str, ...] | None = None) -> str:
        value = self.table.get(key, default)
        if not isinstance(value, str):
            raise self.fail(key, f"must be a string, not {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def boolean(self, key: str, default: bool) -> bool:
        value = self.table.get(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"must be true or false, not {value!r}")
        return value
