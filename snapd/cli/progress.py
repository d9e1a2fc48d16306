"""Progress of a long command on stderr, only when stderr is a terminal (a log file or a pipe gets
nothing): a counted stage (``writing rows 1,200,000 / 5,294,785 (23 %)``) or, for one long call
that reports nothing, the seconds it has taken so far; one line redrawn in place, at most every
0.2 s, and left standing with its final figure when the stage ends."""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TextIO, TypeVar

T = TypeVar("T")

REDRAW_S = 0.2
TICK_S = 1.0  # a timed stage is redrawn this often while it runs


class Progress:
    """``Progress("snapd sim")``: ``track(items, label, total)``, ``count(label, total)`` or
    ``with timed(label):``; each stage ends with a newline."""

    def __init__(
        self,
        prefix: str,
        stream: TextIO | None = None,
        *,
        enabled: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = _is_terminal(self.stream) if enabled is None else enabled
        self.prefix = prefix
        self._clock = clock
        self._lock = threading.Lock()
        self._label = ""
        self._done = 0
        self._total: int | None = None
        self._started = 0.0
        self._drawn_at = -1e9
        self._width = 0

    def count(self, label: str, total: int) -> Callable[[int], None]:
        """A counted stage; the function returned sets how many are done. ``end()`` closes it."""
        self._begin(label, total)

        def advance(done: int) -> None:
            self._done = done
            self._draw()

        return advance

    def track(self, items: Iterable[T], label: str, total: int) -> Iterator[T]:
        """``items`` unchanged, counted as they pass; the stage ends with them."""
        advance = self.count(label, total)
        step = max(total // 500, 1)
        done = 0
        for item in items:
            yield item
            done += 1
            if done % step == 0:
                advance(done)
        advance(done)
        self.end()

    @contextlib.contextmanager
    def timed(self, label: str) -> Iterator[None]:
        """A stage whose only news is the time it takes, redrawn every second by a thread."""
        self._begin(label, None)
        stop = threading.Event()
        ticker: threading.Thread | None = None
        if self.enabled:

            def tick() -> None:
                while not stop.wait(TICK_S):
                    self._draw(force=True)

            ticker = threading.Thread(target=tick, name="progress", daemon=True)
            ticker.start()
        try:
            yield
        finally:
            stop.set()
            if ticker is not None:
                ticker.join()
            self.end()

    def end(self) -> None:
        """Draw the stage's final figure and leave it on its own line."""
        if not self._label:
            return
        self._draw(force=True)
        if self.enabled:
            with self._lock:
                self.stream.write("\n")
                self.stream.flush()
                self._width = 0
        self._label = ""

    def _begin(self, label: str, total: int | None) -> None:
        self.end()
        self._label, self._total, self._done, self._started = label, total, 0, self._clock()
        self._draw(force=True)

    def _text(self) -> str:
        if self._total is None:
            return f"{self.prefix}: {self._label} ... {self._clock() - self._started:.0f} s"
        share = 100.0 * self._done / self._total if self._total else 100.0
        return f"{self.prefix}: {self._label} {self._done:,} / {self._total:,} ({share:.0f} %)"

    def _draw(self, *, force: bool = False) -> None:
        if not self.enabled:
            return
        with self._lock:
            now = self._clock()
            if not force and now - self._drawn_at < REDRAW_S:
                return
            self._drawn_at = now
            text = self._text()
            pad = " " * max(self._width - len(text), 0)  # rub out a longer line drawn before
            self._width = len(text)
            self.stream.write(f"\r{text}{pad}")
            self.stream.flush()


def _is_terminal(stream: TextIO) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False
