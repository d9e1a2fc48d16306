"""The cyclic garbage collector paused while large acyclic structures are built.

Reading a measurements file or building a solve's arrays makes hundreds of thousands of small
objects (a 10,000-sensor file has some 285,000 rows) and no reference cycles: the collector's
passes, triggered by the allocations, walk the growing lists again and again and free nothing.
"""

from __future__ import annotations

import contextlib
import gc
from collections.abc import Iterator


@contextlib.contextmanager
def paused() -> Iterator[None]:
    """No cyclic collection inside the block; the collector as it was after it (nesting is fine)."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
