"""The unit file passes `systemd-analyze verify` (only the absent ExecStart binary may be reported),
and the udev rule is well-formed."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from tests.timeouts import scaled

SYSTEMD = Path(__file__).resolve().parents[1] / "systemd"
UNIT = SYSTEMD / "wsn-snapd.service"
RULE = SYSTEMD / "99-snapd-relay.rules"
VENV_SNAPD = "/opt/venvs/wsn-snapd/bin/snapd"
# CI has no snapd in /opt/venvs/wsn-snapd (scripts/check-deb verifies the installed unit, where
# it is): the one message allowed.
_ABSENT_BINARY = re.compile(
    rf"^wsn-snapd\.service: Command {re.escape(VENV_SNAPD)} is not executable: No such file"
)


def _directives(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        if line and not line.startswith(("#", "[")):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


@pytest.mark.skipif(
    shutil.which("systemd-analyze") is None,
    reason="systemd-analyze not installed (make test installs it as root)",
)
def test_systemd_analyze_verify_reports_nothing_but_the_absent_binary(tmp_path: Path) -> None:
    done = subprocess.run(
        ["systemd-analyze", "verify", str(UNIT)],
        capture_output=True,
        text=True,
        check=False,
        timeout=scaled(60),
    )
    messages = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    unexpected = [m for m in messages if not _ABSENT_BINARY.match(m)]
    assert unexpected == []


def test_the_unit_has_the_promised_settings() -> None:
    d = _directives(UNIT.read_text(encoding="utf-8"))
    assert d["Type"] == ["notify"]
    assert d["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    assert int(d["WatchdogSec"][0]) > 0
    for key, value in [
        ("DynamicUser", "yes"),
        ("StateDirectory", "wsn-snapd"),
        ("ProtectSystem", "strict"),
        ("SupplementaryGroups", "dialout"),
        ("NoNewPrivileges", "yes"),
        ("PrivateTmp", "yes"),
        ("ProtectHome", "yes"),
        ("DevicePolicy", "closed"),
    ]:
        assert d[key] == [value], key
    assert "char-ttyUSB rw" in d["DeviceAllow"]
    # The venv of the Debian package and of the README's install by hand, and the conffile.
    assert d["ExecStart"][0].split() == [VENV_SNAPD, "run", "--config", "/etc/wsn-snapd/snapd.toml"]


_RULE_PAIR = re.compile(r'^[A-Z_]+(\{[A-Za-z_]+\})?(==|!=|\+=|=|:=)"[^"]*"$')


def test_the_udev_rule_is_well_formed() -> None:
    rules = [
        line for line in RULE.read_text(encoding="utf-8").splitlines() if line and not line.startswith("#")
    ]
    assert rules
    for rule in rules:
        pairs = [p.strip() for p in rule.split(",")]
        assert all(_RULE_PAIR.match(p) for p in pairs), rule
        assert 'SUBSYSTEM=="tty"' in pairs
        assert 'SYMLINK+="snapd-relay"' in pairs
