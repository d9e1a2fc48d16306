"""Whether the peers' libraries (the ``bench`` extra: GTSAM, scikit-learn) are installed."""

from __future__ import annotations

import importlib.util


def missing(*modules: str) -> bool:
    """True, after saying so on stdout, when one of ``modules`` cannot be imported: the benchmark
    then skips (exit 0) rather than measuring snapd without its peers."""
    absent = [m for m in modules if importlib.util.find_spec(m) is None]
    if absent:
        print(f"skipped: the peers need the bench extra ({', '.join(absent)}: pip install -e '.[bench]')")
    return bool(absent)
