"""How long the tests wait: one setting stretches every deadline they give real processes.

``SNAPD_TEST_TIMEOUT_SCALE`` (default 1) multiplies the deadlines of the tests that wait on the
real daemon, the simulator or a browser, and pytest's per-test timeout (``tests/conftest.py``).
The deadlines are bounds on a hang, not speed checks: a test waits on a condition and returns as
soon as it holds, so a larger scale only makes a hung test take longer to fail. Raise it on a
machine much busier than a loaded 2-core one (``docs/reliability.md``: the suite under load).
"""

from __future__ import annotations

import os

_NAME = "SNAPD_TEST_TIMEOUT_SCALE"


def _scale() -> float:
    text = os.environ.get(_NAME, "").strip()
    if not text:
        return 1.0
    try:
        value = float(text)
    except ValueError:
        raise SystemExit(f"{_NAME}={text!r}: not a number") from None
    if not 0.1 <= value <= 100.0:
        raise SystemExit(f"{_NAME}={text!r}: must be in 0.1..100")
    return value


TIMEOUT_SCALE = _scale()


def scaled(seconds: float) -> float:
    """``seconds`` times SNAPD_TEST_TIMEOUT_SCALE."""
    return seconds * TIMEOUT_SCALE
