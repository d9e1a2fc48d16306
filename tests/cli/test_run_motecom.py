"""``snapd run`` takes TinyOS's ``MOTECOM`` when neither ``--serial`` nor the configuration names
a port; ``--sf-listen`` only on loopback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from snapd.cli.run import with_motecom
from snapd.config import load_settings
from snapd.errors import ConfigError
from tests.e2e.proc import FAST_ENV, REPO, free_port, running_daemon
from tests.timeouts import scaled


def test_motecom_names_the_port_only_when_nothing_else_does() -> None:
    env = {"MOTECOM": "sf@127.0.0.1:9002"}
    settings, cli = with_motecom(load_settings(None, env={}), {}, None, env)
    assert settings.serial.url == "sf@127.0.0.1:9002"
    assert cli == {"serial.url": "sf@127.0.0.1:9002"}  # kept for SIGHUP's reload
    given = load_settings(None, env={}, overrides={"serial.url": "/dev/ttyUSB0"})
    assert with_motecom(given, {}, None, env)[0].serial.url == "/dev/ttyUSB0"
    assert with_motecom(load_settings(None, env={}), {}, None, {})[0].serial.url == ""


def test_a_bad_motecom_is_a_config_error_naming_it() -> None:
    with pytest.raises(ConfigError, match=r"MOTECOM: serial URL 'network@relay': expected network@HOST:PORT"):
        with_motecom(load_settings(None, env={}), {}, None, {"MOTECOM": "network@relay"})


@pytest.mark.parametrize("option", ["--serial", "--config", "--state-dir", "--calibration", "--listen"])
def test_an_empty_option_value_exits_78_naming_it(tmp_path: Path, option: str) -> None:
    # `snapd run --serial "$PTY"` with PTY unset: an error, not the embedded demo network.
    done = subprocess.run(
        [sys.executable, "-m", "snapd.cli", "run", option, ""],
        cwd=REPO,
        env={"PATH": "/usr/bin:/bin", **FAST_ENV},
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )
    assert done.returncode == 78, done.stderr
    assert f"{option}: an empty value; name it or leave the option out" in done.stderr
    assert "Traceback" not in done.stderr


def test_sf_listen_is_refused_off_loopback() -> None:
    with pytest.raises(ConfigError, match=r"serial\.sf_listen: .*0\.0\.0\.0 is not a loopback address"):
        load_settings(None, env={}, overrides={"serial.sf_listen": "0.0.0.0:9002"})
    assert load_settings(None, env={}, overrides={"serial.sf_listen": "127.0.0.1:9002"}).serial.sf_listen


def test_snapd_run_with_a_bad_motecom_exits_78(tmp_path: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "snapd.cli", "run", "--state-dir", str(tmp_path), "--listen", "127.0.0.1:0"],
        cwd=REPO,
        env={"PATH": "/usr/bin:/bin", "MOTECOM": "sf@nohost", **FAST_ENV},
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )
    assert done.returncode == 78, done.stderr
    assert "MOTECOM: serial URL 'sf@nohost': expected sf@HOST:PORT" in done.stderr


async def test_snapd_run_uses_motecom(tmp_path: Path) -> None:
    # Nothing listens there: the daemon runs (no demo on the simulator) and waits for the link.
    address = f"sf@127.0.0.1:{free_port()}"
    async with running_daemon(tmp_path, env={"MOTECOM": address}) as daemon:
        _, health = await daemon.get("/api/v1/health")
        assert (health["serial"], health["link"]) == (address, "down")
        assert f"relay on {address}" in daemon.log()
