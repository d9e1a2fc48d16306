"""The Debian packaging (debian/) agrees with the project: version, the files it installs, the
venv path the unit starts. scripts/check-deb builds and installs the package itself (as root)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import snapd

ROOT = Path(__file__).resolve().parents[1]
DEBIAN = ROOT / "debian"
VENV = "/opt/venvs/wsn-snapd"


def _exec_start() -> list[str]:
    unit = (ROOT / "systemd" / "wsn-snapd.service").read_text(encoding="utf-8")
    found = re.search(r"^ExecStart=(.*)$", unit, re.MULTILINE)
    assert found is not None
    return found.group(1).split()


def test_the_package_version_is_snapds() -> None:
    first = (DEBIAN / "changelog").read_text(encoding="utf-8").splitlines()[0]
    found = re.fullmatch(r"wsn-snapd \(([^)]+)\) \S+; urgency=\w+", first)
    assert found is not None, first
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    # A native package: its version is snapd's own, with no Debian revision.
    assert found.group(1) == project["version"] == snapd.__version__
    assert (DEBIAN / "source" / "format").read_text(encoding="utf-8").strip() == "3.0 (native)"


def test_every_installed_file_exists_and_the_unit_and_config_are_among_them() -> None:
    lines = (DEBIAN / "wsn-snapd.install").read_text(encoding="utf-8").splitlines()
    pairs = [line.split() for line in lines if line.strip()]
    assert all(len(pair) == 2 for pair in pairs), pairs
    for source, _ in pairs:
        assert (ROOT / source).is_file(), source
    assert ["systemd/wsn-snapd.service", "lib/systemd/system/"] in pairs
    assert ["config/snapd.toml", "etc/wsn-snapd/"] in pairs  # under /etc: a conffile
    assert ["systemd/99-snapd-relay.rules", "lib/udev/rules.d/"] in pairs


def test_the_unit_starts_the_packaged_venv_with_the_packaged_configuration() -> None:
    argv = _exec_start()
    assert argv[0] == f"{VENV}/bin/snapd"
    assert argv[1:] == ["run", "--config", "/etc/wsn-snapd/snapd.toml"]
    links = (DEBIAN / "wsn-snapd.links").read_text(encoding="utf-8").split()
    assert links == [f"{VENV.lstrip('/')}/bin/snapd", "usr/bin/snapd"]
    # dh-virtualenv's default place for the package wsn-snapd is /opt/venvs/wsn-snapd.
    rules = (DEBIAN / "rules").read_text(encoding="utf-8")
    assert f"VENV := debian/wsn-snapd{VENV}" in rules
    assert "--install-suffix" not in rules


def test_the_package_and_build_leftovers_are_ignored_by_git() -> None:
    ignored = (ROOT / ".gitignore").read_text(encoding="utf-8").splitlines()
    assert "/wsn-snapd_*.deb" in ignored
    assert "/debian/wsn-snapd/" in ignored
