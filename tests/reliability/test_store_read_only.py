"""Regression: a database left by a running daemon (WAL and shared-memory files beside it) on a
read-only mount is refused at open, naming store.state_dir, instead of failing at the first write.

Found by benchmarks.reliability.storage.read_only: SQLite opened such a file read-only without a
word, and ``snapd run`` then died with exit 1 at its first write instead of exit 78.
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


_SCRIPT = """
import shutil, subprocess, sys
from pathlib import Path
from snapd.errors import ConfigError
from snapd.store import Store
src, mount = Path(sys.argv[1]), Path(sys.argv[2])
store = Store.open(src)  # kept open: the -wal and -shm files exist, as under a running daemon
store.create_round(polls=3, give_up=1, tx_power=None, continuous=False, calibration=None)
state = mount / "state"
state.mkdir()
for p in src.iterdir():
    shutil.copy2(p, state / p.name)
store.close()
subprocess.run(["mount", "-o", "remount,ro", str(mount)], check=True)
try:
    Store.open(state)
except ConfigError as err:
    print("config-error:", err)
else:
    print("opened")
"""


@pytest.mark.skipif(not _namespaces_work(), reason="unprivileged mount namespaces unavailable")
def test_a_wal_database_on_a_read_only_mount_is_a_config_error(tmp_path: Path) -> None:
    mount = tmp_path / "mnt"
    mount.mkdir()
    src = tmp_path / "src"
    script = 'mount -t tmpfs -o size=4m tmpfs "$0" && exec "$1" -c "$2" "$3" "$0"'
    done = subprocess.run(
        [*_UNSHARE, "sh", "-c", script, str(mount), sys.executable, _SCRIPT, str(src)],
        capture_output=True,
        text=True,
        check=False,
        timeout=scaled(60),
    )
    assert done.returncode == 0, done.stderr
    assert "config-error: store.state_dir: " in done.stdout
    assert "the state directory is read-only" in done.stdout
