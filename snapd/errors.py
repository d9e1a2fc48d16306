"""Errors that reach the user as one clear line and an exit code (README: 0, 1, 2, 78), never a traceback."""

from __future__ import annotations

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_CONFIG = 78


class SnapdError(Exception):
    """An error meant for the user: its message says what is wrong; ``exit_code`` says how to exit."""

    exit_code = EXIT_FAILURE


class UsageError(SnapdError):
    """Bad usage or a bad input file (exit 2)."""

    exit_code = EXIT_USAGE


class InputFileError(UsageError):
    """A bad input file: the message names the file, the line and the field."""

    def __init__(self, path: str, problem: str, *, line: int | None = None, field: str | None = None) -> None:
        where = path
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f": field {field!r}"
        super().__init__(f"{where}: {problem}")
        self.path = path
        self.line = line
        self.field = field
        self.problem = problem


class ConfigError(SnapdError):
    """A bad configuration value (exit 78, EX_CONFIG): the message names the setting."""

    exit_code = EXIT_CONFIG
