"""The daemon's log lines: syslog priority prefixes for journald, readable lines on a terminal.

Under systemd (stderr connected to the journal, ``JOURNAL_STREAM``), each line starts with
``<N>``, the syslog priority journald reads (sd-daemon(3)); on a terminal a line carries the time
and the level. The ``trace`` level (``TRACE``, below DEBUG) shows every raw byte.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
import warnings
from collections.abc import Iterator, Mapping
from typing import IO, Literal

TRACE = 5
"""A logging level below DEBUG: the wire's raw bytes in and out (``snapd.wire.link``)."""
logging.addLevelName(TRACE, "TRACE")

LEVELS: Mapping[str, int] = {
    "trace": TRACE,
    "debug": logging.DEBUG,
    "info": logging.INFO,
    "warning": logging.WARNING,
    "error": logging.ERROR,
}

# syslog priorities (sd-daemon(3)): 3 error, 4 warning, 5 notice, 6 info, 7 debug.
_PRIORITY = ((logging.ERROR, 3), (logging.WARNING, 4), (logging.INFO, 6))


def priority(levelno: int) -> int:
    """The syslog priority of a logging level (journald's ``<N>`` prefix)."""
    for threshold, prio in _PRIORITY:
        if levelno >= threshold:
            return prio
    return 7


class JournalFormatter(logging.Formatter):
    """``<6>snapd.rounds.engine: message``: journald stores the time and parses the priority."""

    def format(self, record: logging.LogRecord) -> str:
        text = f"{record.name}: {record.getMessage()}"
        if record.exc_info:
            text += "\n" + self.formatException(record.exc_info)
        prefix = f"<{priority(record.levelno)}>"
        return "\n".join(prefix + line for line in text.splitlines())


class TextFormatter(logging.Formatter):
    """``08:40:01.123 INFO  snapd.rounds.engine: message`` (UTC), for a terminal."""

    def __init__(self) -> None:
        super().__init__("%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s", "%H:%M:%S")

    def formatTime(self, record: logging.LogRecord, datefmt: str | None = None) -> str:
        return time.strftime(datefmt or "%H:%M:%S", time.gmtime(record.created))


def under_journal(env: Mapping[str, str] | None = None, stream: IO[str] | None = None) -> bool:
    """True when ``stream`` (stderr) is the journal: JOURNAL_STREAM names its device and inode."""
    env = os.environ if env is None else env
    value = env.get("JOURNAL_STREAM", "")
    if not value:
        return False
    stream = sys.stderr if stream is None else stream
    try:
        st = os.fstat(stream.fileno())
    except (OSError, ValueError, AttributeError):
        return False
    return value == f"{st.st_dev}:{st.st_ino}"


def setup_logging(
    level: str = "info",
    fmt: Literal["auto", "journal", "text"] = "auto",
    *,
    stream: IO[str] | None = None,
) -> logging.Handler:
    """Send the ``snapd`` loggers to stderr (or ``stream``) at ``level``; returns the handler."""
    stream = sys.stderr if stream is None else stream
    journal = fmt == "journal" or (fmt == "auto" and under_journal(stream=stream))
    handler = logging.StreamHandler(stream)
    handler.setFormatter(JournalFormatter() if journal else TextFormatter())
    root = logging.getLogger("snapd")
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(LEVELS[level])
    root.propagate = False
    # aiohttp's access log would add a line per request; its errors still come through.
    logging.getLogger("aiohttp").setLevel(logging.WARNING)
    logging.getLogger("aiohttp").addHandler(handler)
    return handler


@contextlib.contextmanager
def numeric_warnings_logged(logger: logging.Logger) -> Iterator[None]:
    """numpy's RuntimeWarnings (an invalid value, an overflow) raised inside go to ``logger`` at
    debug level, never to the user's terminal: a result they spoil is flagged by the estimator
    (not localizable, not converged), and that is what the user is told. Other warnings pass on.
    Not thread-safe (``warnings`` state is global): for a command's or a worker process's own call."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        yield
    for w in caught:
        if issubclass(w.category, RuntimeWarning):
            logger.debug("numeric warning: %s (%s:%d)", w.message, w.filename, w.lineno)
        else:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
