"""A read-only and a full state directory, on real tmpfs mounts in a private mount namespace.

The child process runs under ``unshare --user --map-root-user --mount``: its mounts vanish with
it and need no privileges outside (the test skips where user namespaces are not allowed).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.timeouts import scaled

_UNSHARE = ["unshare", "--user", "--map-root-user", "--mount"]


def _namespaces_work() -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run([*_UNSHARE, "true"], capture_output=True, check=False, timeout=scaled(10))
    return probe.returncode == 0


pytestmark = pytest.mark.skipif(not _namespaces_work(), reason="unprivileged mount namespaces unavailable")


def _in_tmpfs(directory: Path, size: str, code: str) -> str:
    """Run ``code`` (Python; ``D`` is the mount point) with a fresh tmpfs of ``size`` on it."""
    directory.mkdir()
    script = f'mount -t tmpfs -o size={size} tmpfs "$0" && exec "$1" -c "$2"'
    prelude = f"from pathlib import Path\nD = Path({str(directory)!r})\n"
    done = subprocess.run(
        [*_UNSHARE, "sh", "-c", script, str(directory), sys.executable, prelude + code],
        capture_output=True,
        text=True,
        check=False,
        timeout=scaled(60),
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_a_read_only_state_dir_is_a_config_error_naming_it(tmp_path: Path) -> None:
    out = _in_tmpfs(
        tmp_path / "state",
        "1m",
        """
import subprocess
from snapd.errors import ConfigError
from snapd.store import Store
Store.open(D).close()
subprocess.run(["mount", "-o", "remount,ro", str(D)], check=True)
try:
    Store.open(D)
except ConfigError as err:
    print("config-error:", err)
with Store.open(D, readonly=True) as reader:
    print("readable:", reader.round_counter())
""",
    )
    assert f"config-error: store.state_dir: {tmp_path / 'state' / 'snapd.sqlite3'}: " in out
    assert "read-only" in out
    assert "readable: 0" in out


def test_a_full_state_dir_is_a_store_error_and_loses_no_committed_sample(tmp_path: Path) -> None:
    out = _in_tmpfs(
        tmp_path / "state",
        "256k",
        """
from snapd.domain import Sample
from snapd.store import Store, StoreError
store = Store.open(D)
r = store.create_round(polls=1, give_up=0)
returned = 0
try:
    for seq in range(0, 10**6, 50):
        returned += len(store.add_samples(r.id, 1, [Sample(2, 1, -50.0, seq=s, t=1.0) for s in range(seq, seq + 50)]))
except StoreError as err:
    print("store-error:", err)
print("returned:", returned, "stored:", store.count_samples(r.id))
""",
    )
    assert "store-error: " in out
    assert "snapd.sqlite3: no space left" in out
    returned, stored = out.split("returned: ")[1].split(" stored: ")
    assert int(returned) == int(stored) > 0
