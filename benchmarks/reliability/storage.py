"""Storage faults: a full disk and a read-only state directory, against the real daemon.

As root, the state directory is a tiny tmpfs mounted here (filled with a file, remounted
read-only); otherwise the daemon's RLIMIT_FSIZE is lowered (full) and the directory and file are
made read-only with chmod. Expected: a clear error (the round ``failed`` with a reason, or exit 78
naming ``store.state_dir`` at start), the API keeps answering, nothing stored before is lost, the
file passes ``PRAGMA integrity_check``, and rounds work again once the space or the write
permission is back.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import os
import resource
import stat
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

from benchmarks.reliability.faults import finish, rig, samples_at_least, tally
from benchmarks.reliability.ledger import DB_NAME, FaultResult, read_store


def can_mount() -> bool:
    return os.geteuid() == 0


@contextlib.contextmanager
def tmpfs(path: Path, size_kib: int) -> Iterator[Path]:
    """A tmpfs of ``size_kib`` at ``path`` (root only), unmounted however the block ends."""
    path.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs", str(path)], check=True)
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _remount(path: Path, mode: str) -> None:
    subprocess.run(["mount", "-o", f"remount,{mode}", str(path)], check=True)


def _fill(directory: Path, limit_bytes: int) -> Path:
    """Write zeros until the filesystem is full (ENOSPC) or ``limit_bytes``; the filler file."""
    filler = directory / "filler"
    block = b"\0" * 4096
    written = 0
    with filler.open("wb", buffering=0) as out:
        while written < limit_bytes:
            try:
                written += out.write(block)
            except OSError:
                break
    return filler


def _db_files(state_dir: Path) -> list[Path]:
    return [p for p in state_dir.glob(DB_NAME + "*") if p.is_file()]


def _limit_file_size(pid: int, limit: int) -> None:
    resource.prlimit(pid, resource.RLIMIT_FSIZE, (limit, limit))


async def full_disk(workdir: Path, *, polls: int = 40) -> FaultResult:
    """One round stored; the disk fills in the middle of the next; a round asked for while full;
    space freed; a round again.

    Expected: the cut round ends (failed, with a reason) instead of hanging, a round asked for
    while full is refused with a 4xx naming the problem, every sample stored before is kept.
    Recovery: from freeing the space until the next round completes.
    """
    result = FaultResult("disk full mid-round, then space freed")
    t0 = time.monotonic()
    mount = workdir / "disk"
    with contextlib.ExitStack() as stack:
        if can_mount():
            stack.enter_context(tmpfs(mount, 4096))
            result.notes.append("4 MiB tmpfs")
        state = mount / "state"
        async with rig(workdir, state_dir=state) as r:
            first = await r.daemon.start_round(10)
            tally(result, await r.daemon.wait_round(first["id"]))
            before = read_store(state).samples
            cut = await r.daemon.start_round(polls)
            await samples_at_least(r.daemon, cut["id"], 20)
            if can_mount():
                filler = _fill(mount, 64 << 20)
            else:
                size = max(p.stat().st_size for p in _db_files(state))
                _limit_file_size(r.daemon.pid, size)
                result.notes.append("RLIMIT_FSIZE")
            ended = await r.daemon.wait_round(cut["id"])
            tally(result, ended)
            result.notes.append(f"cut round {ended['state']} ({ended.get('reason')})")
            status, body = await r.daemon.post("/api/v1/rounds", {"polls": 5})
            result.notes.append(f"POST while full: {status} {str(body)[:80]}")
            result.checks["a round asked for while full: 4xx"] = 400 <= status < 500
            status, _ = await r.daemon.get("/api/v1/health")
            result.checks["health answers while full"] = status == 200
            t = time.monotonic()
            if can_mount():
                filler.unlink()
            else:
                _limit_file_size(r.daemon.pid, resource.RLIM_INFINITY)
            again = await r.daemon.start_round(10)
            tally(result, await r.daemon.wait_round(again["id"]))
            result.recover_s.append(time.monotonic() - t)
            result.refused_ok = True
            done = await finish(result, r, t0)
            after = read_store(state).samples
            done.checks["every earlier sample kept"] = all(after.get(k) == v for k, v in before.items())
            done.checks["the cut round failed store_failed"] = ended.get("reason") == "store_failed"
            if done.received is not None:
                done.notes.append(f"{done.received - done.stored} samples refused while full")
            return done
    raise AssertionError("unreachable")  # pragma: no cover


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


async def read_only(workdir: Path, *, polls: int = 10) -> FaultResult:
    """A state directory that holds a database turns read-only while the daemon is stopped (a
    read-only mount, the usual way this happens); the daemon is started on it; then write access
    is back and it is started again.

    Expected: exit 78 with a message naming ``store.state_dir`` and the problem, the file byte
    for byte unchanged, then a normal start with every earlier sample kept. (A mount cannot turn
    read-only under a process that holds files open for writing: remount fails with EBUSY.)
    Recovery: from write access back until the restarted daemon completed a round.
    """
    result = FaultResult("state directory read-only at start")
    t0 = time.monotonic()
    mount = workdir / "rodisk"
    with contextlib.ExitStack() as stack:
        root = can_mount()
        if root:
            stack.enter_context(tmpfs(mount, 8192))
        else:
            result.notes.append("chmod")
        state = mount / "state"

        def protect(on: bool) -> None:
            if root:
                _remount(mount, "ro" if on else "rw")
                return
            for p in _db_files(state):
                p.chmod(stat.S_IRUSR if on else stat.S_IRUSR | stat.S_IWUSR)
            state.chmod(stat.S_IRUSR | stat.S_IXUSR if on else stat.S_IRWXU)

        async with rig(workdir, state_dir=state) as r:
            first = await r.daemon.start_round(polls)
            tally(result, await r.daemon.wait_round(first["id"]))
            await r.daemon.close()  # SIGTERM: a clean stop, no file left open
            before = read_store(state).samples
            protect(True)
            try:
                digest = _sha256(state / DB_NAME)
                proc = r.daemon.spawn()
                code = await asyncio.to_thread(proc.wait, 60)
                log = r.daemon.log().splitlines()
                line = next((ln for ln in reversed(log) if "store.state_dir" in ln), "")
                unchanged = _sha256(state / DB_NAME) == digest
                result.notes.append(f"exit {code}: {line.strip()[:110]!r}")
                result.checks["exit 78 naming store.state_dir"] = code == 78 and bool(line)
                result.checks["the file unchanged"] = unchanged
            finally:
                protect(False)
            t = time.monotonic()
            await r.daemon.start()
            await r.daemon.wait_for("/api/v1/nodes", lambda b: len(b["nodes"]) >= 5, timeout_s=60)
            again = await r.daemon.start_round(polls)
            tally(result, await r.daemon.wait_round(again["id"]))
            result.recover_s.append(time.monotonic() - t)
            done = await finish(result, r, t0, lifetime_rounds={int(again["wire_id"])})
            after = read_store(state).samples
            done.checks["every earlier sample kept"] = all(after.get(k) == v for k, v in before.items())
            return done
    raise AssertionError("unreachable")  # pragma: no cover
