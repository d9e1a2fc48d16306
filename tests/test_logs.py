"""Log lines: journald priority prefixes under systemd, readable lines on a terminal."""

from __future__ import annotations

import io
import logging
import os
import tempfile

import pytest

from snapd.logs import TRACE, priority, setup_logging, under_journal


@pytest.fixture(autouse=True)
def _restore_snapd_logger() -> object:
    logger = logging.getLogger("snapd")
    handlers, level, propagate = list(logger.handlers), logger.level, logger.propagate
    yield None
    logger.handlers[:] = handlers
    logger.setLevel(level)
    logger.propagate = propagate


@pytest.mark.parametrize(
    ("level", "prio"),
    [
        (logging.ERROR, 3),
        (logging.CRITICAL, 3),
        (logging.WARNING, 4),
        (logging.INFO, 6),
        (logging.DEBUG, 7),
        (TRACE, 7),
    ],
)
def test_levels_map_to_syslog_priorities(level: int, prio: int) -> None:
    assert priority(level) == prio


def test_journal_lines_carry_the_priority_on_every_line() -> None:
    out = io.StringIO()
    setup_logging("info", "journal", stream=out)
    log = logging.getLogger("snapd.test")
    log.warning("link down (%s)", "EOF")
    log.info("two\nlines")
    log.debug("not shown at info")
    assert out.getvalue().splitlines() == ["<4>snapd.test: link down (EOF)", "<6>snapd.test: two", "<6>lines"]


def test_text_lines_have_time_and_level_and_trace_shows_raw_bytes() -> None:
    out = io.StringIO()
    setup_logging("trace", "text", stream=out)
    logging.getLogger("snapd.wire.link").log(TRACE, "rx %s", "7e 45")
    (line,) = out.getvalue().splitlines()
    assert line.endswith("TRACE   snapd.wire.link: rx 7e 45")
    assert line[2] == ":"  # HH:MM:SS.mmm first


def test_journal_is_detected_from_journal_stream_matching_stderr() -> None:
    with tempfile.TemporaryFile("w+") as stream:
        st = os.fstat(stream.fileno())
        assert under_journal({"JOURNAL_STREAM": f"{st.st_dev}:{st.st_ino}"}, stream)
        assert not under_journal({"JOURNAL_STREAM": "1:2"}, stream)
        assert not under_journal({}, stream)
