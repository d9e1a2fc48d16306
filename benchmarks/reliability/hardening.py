"""``systemd-analyze security --offline=yes`` on the unit: the score and every remaining exposure,
each with the reason it stays (docs/reliability.md repeats them).
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

UNIT = Path(__file__).resolve().parents[2] / "systemd" / "wsn-snapd.service"

# Why each exposure the analyzer still reports is there; a new one without a reason fails the
# quick test, so that a weakened unit is noticed.
WHY: dict[str, str] = {
    "RootDirectory=/RootImage=": "a Python daemon in a venv under /opt: a private root image would have to "
    "ship the interpreter and every wheel; ProtectSystem=strict already makes the host's tree read-only",
    "SupplementaryGroups=": "dialout: the group that owns the relay's /dev/ttyUSB* (the only way a "
    "DynamicUser may open it)",
    "PrivateDevices=": "the relay is a serial device; DevicePolicy=closed with DeviceAllow= for the "
    "ttyUSB and ttyACM classes only is the narrow form of it",
    "MemoryDenyWriteExecute=": "libffi (ctypes, cffi in dependencies) may need writable+executable "
    "closures: a daemon that dies on an import is worse",
    "RestrictAddressFamilies=~AF_UNIX": "sd_notify (READY, WATCHDOG) and the journal are AF_UNIX sockets",
    "RestrictAddressFamilies=~AF_(INET|INET6)": "the HTTP API is a TCP socket (and socket:// serial "
    "URLs, ser2net, are TCP clients)",
    "PrivateNetwork=": "the HTTP API must be reachable from the host; IPAddressDeny=any with "
    "IPAddressAllow=localhost confines it to loopback",
    "PrivateUsers=": "a user namespace would unmap the dialout group, so the serial device could "
    "not be opened",
    "DeviceAllow=": "char-rtc:r is added by systemd itself for ProtectClock=; ttyUSB/ttyACM rw is the relay",
    "IPAddressDeny=": "the allow list is localhost only; widen it (and set a token) to serve a LAN",
}


@dataclass(frozen=True)
class Exposure:
    setting: str
    description: str
    weight: float

    @property
    def why(self) -> str:
        return WHY.get(self.setting, "")


@dataclass(frozen=True)
class Hardening:
    score: float
    verdict: str
    exposures: tuple[Exposure, ...]


def analyze(unit: Path = UNIT) -> Hardening | None:
    """The analyzer's verdict, or None when systemd-analyze is not installed."""
    tool = shutil.which("systemd-analyze")
    if tool is None:
        return None
    done = subprocess.run(
        [tool, "security", "--offline=yes", "--no-pager", str(unit)],
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    text = done.stdout + done.stderr
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", text)
    if found is None:
        raise RuntimeError(f"systemd-analyze security gave no score:\n{text[-2000:]}")
    exposures = []
    for line in text.splitlines():
        m = re.match(r"✗ (\S+)\s+(.*?)\s+([0-9.]+)\s*$", line)
        if m:
            exposures.append(Exposure(m.group(1), m.group(2).strip(), float(m.group(3))))
    return Hardening(float(found.group(1)), found.group(2), tuple(exposures))
