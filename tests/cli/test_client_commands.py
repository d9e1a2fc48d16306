"""The client commands (`snapd status`, `nodes`, `positions`, `rounds`, `calibration`) against a
real daemon on loopback running the embedded simulator; and what they say when there is none."""

from __future__ import annotations

import asyncio
import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from snapd.cli import positions as positions_cli
from snapd.cli.main import main
from tests.e2e.proc import REPO, SIM_URL, free_port, kill, spawn
from tests.timeouts import scaled

pytestmark = pytest.mark.slow

TOKEN = "s3cret-token"
COMMANDS = (
    ["status"],
    ["nodes"],
    ["positions"],
    ["positions", "--watch"],
    ["rounds", "list"],
    ["calibration", "show"],
)


class Daemon:
    def __init__(self, tmp: Path, env: dict[str, str] | None = None, port: int | None = None) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = tmp / "snapd.log"
        self.proc = spawn(
            ["--listen", f"127.0.0.1:{self.port}", "--serial", SIM_URL],
            state_dir=tmp / "state",
            env=env,
            log_path=self.log_path,
        )

    def get(self, path: str) -> Any:
        with urllib.request.urlopen(self.url + "/api/v1" + path, timeout=scaled(10)) as resp:
            return json.loads(resp.read())

    def wait_for(self, path: str, check: Any, timeout_s: float = scaled(60.0)) -> Any:
        deadline = time.monotonic() + timeout_s
        body: Any = None
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise AssertionError(
                    f"snapd exited with {self.proc.returncode}:\n{self.log_path.read_text()}"
                )
            try:
                body = self.get(path)
                if check(body):
                    return body
            except OSError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"GET {path}: condition not met in {timeout_s} s; last {body!r}")


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    d = Daemon(tmp_path_factory.mktemp("client"))
    try:
        d.wait_for("/health", lambda h: h["nodes"] >= 5)
        yield d
    finally:
        kill(d.proc, signal.SIGTERM)


@pytest.fixture(scope="module")
def token_daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    d = Daemon(tmp_path_factory.mktemp("client-token"), env={"SNAPD_HTTP__API_TOKEN": TOKEN})
    try:
        d.wait_for("/health", lambda h: h["nodes"] >= 5)
        yield d
    finally:
        kill(d.proc, signal.SIGTERM)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def cli(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "snapd.cli", *argv],
        cwd=REPO,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=scaled(60),
        check=False,
    )


@pytest.mark.parametrize("command", COMMANDS)
def test_no_daemon_is_one_line_and_exit_1(capsys: pytest.CaptureFixture[str], command: list[str]) -> None:
    url = f"http://127.0.0.1:{free_port()}"
    code, out, err = run(capsys, *command, "--url", url)
    assert code == 1
    assert out == ""
    assert (
        err
        == f"snapd {command[0]}: cannot reach the daemon at {url} (connection refused): is `snapd run` running there?\n"
    )


def test_no_daemon_from_the_shell_has_no_traceback() -> None:
    port = free_port()
    done = cli("status", env={"SNAPD_HTTP__LISTEN": f"127.0.0.1:{port}"})
    assert done.returncode == 1
    assert done.stderr.count("\n") == 1, done.stderr
    assert f"127.0.0.1:{port} (connection refused)" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (["status", "--url", "ftp://127.0.0.1:1"], "--url wants http://HOST:PORT"),
        (["nodes", "--url", "http://127.0.0.1:99999"], "--url 'http://127.0.0.1:99999'"),
        (["status", "--url", "http://127.0.0.1:8080/api/v1"], "without a path"),
        (["positions", "--count", "2"], "--count goes with --watch"),
        (["positions", "--watch", "--count", "0"], "--count must be at least 1"),
        (["positions", "--reconnect-for", "5"], "--reconnect-for goes with --watch"),
        (["positions", "--watch", "--reconnect-for", "0"], "--reconnect-for must be a positive number"),
        (["rounds", "list", "--limit", "0"], "--limit must be at least 1"),
    ],
)
def test_bad_usage_is_exit_2_naming_it(
    capsys: pytest.CaptureFixture[str], args: list[str], problem: str
) -> None:
    code, _, err = run(capsys, *args)
    assert code == 2
    assert problem in err
    assert err.count("\n") == 1


def test_status_and_nodes(daemon: Daemon, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "status", "--url", daemon.url)
    assert code == 0
    assert "link         up  sim://paper-exp1" in out
    assert "sensors      5" in out
    assert "calibration  scenario (paper-exp1)" in out  # the embedded network's own
    code, out, _ = run(capsys, "nodes", "--url", daemon.url)
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split() == ["id", "state", "rssi", "battery_mv", "tx_power", "fw", "last_seen", "note"]
    assert [line.split()[0] for line in lines[1:]] == ["1", "2", "3", "4", "5"]
    assert lines[1].endswith("relay")  # sensor 1 is the relay of paper-exp1
    assert "UTC" in lines[1]
    code, out, _ = run(capsys, "nodes", "--url", daemon.url, "--json")
    assert code == 0
    assert [n["id"] for n in json.loads(out)["nodes"]] == [1, 2, 3, 4, 5]


def test_a_round_from_start_to_final_positions(daemon: Daemon, capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "rounds", "start", "--polls", "3", "--url", daemon.url)
    assert code == 0
    first, number, state = out.split()
    assert first == "round"
    assert state in ("pending", "running")
    # Two positions updates as JSON lines while the round streams (or is final already).
    code, out, _ = run(capsys, "positions", "--watch", "--count", "2", "--url", daemon.url, "--json")
    assert code == 0
    docs = [json.loads(line) for line in out.splitlines()]
    assert len(docs) == 2
    assert all(d["frame"] == "relative" for d in docs)
    daemon.wait_for(f"/rounds/{number}", lambda r: r["state"] == "complete")
    code, out, _ = run(capsys, "positions", "--url", daemon.url)
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith(f"final positions of round {number}, relative frame (sensor 1 at the origin")
    assert lines[1] == "calibration: scenario"  # the embedded network's, as the positions say
    assert lines[2].split() == [
        "id",
        "x_m",
        "y_m",
        "semi_major_m",
        "semi_minor_m",
        "localizable",
        "flags",
        "mirror_x_m",
        "mirror_y_m",
        "mirror_p",
    ]
    rows = {int(line.split()[0]): line.split() for line in lines[3:] if not line.startswith("mirror:")}
    served = {n["id"]: n for n in daemon.get("/positions")["nodes"]}
    assert set(rows) == set(served) == {1, 2, 3, 4, 5}
    assert float(rows[2][1]) == pytest.approx(served[2]["x"], abs=0.006)
    code, out, _ = run(capsys, "positions", "--round", number, "--url", daemon.url, "--json")
    assert json.loads(out)["stage"] == "final"
    code, out, _ = run(capsys, "rounds", "list", "--url", daemon.url)
    assert code == 0
    header, *listed = out.splitlines()
    assert header.split()[:3] == ["id", "state", "reason"]
    assert listed[0].split()[:2] == [number, "complete"]
    code, out, _ = run(capsys, "rounds", "list", "--json", "--url", daemon.url)
    assert json.loads(out)["rounds"][0]["id"] == int(number)


def test_stop_the_running_round_and_nothing_to_stop(
    daemon: Daemon, capsys: pytest.CaptureFixture[str]
) -> None:
    daemon.wait_for("/health", lambda h: h["round"] is None)
    code, _, err = run(capsys, "rounds", "stop", "--url", daemon.url)
    assert code == 2
    assert "no round is running" in err
    code, out, _ = run(capsys, "rounds", "start", "--continuous", "--url", daemon.url, "--json")
    started = json.loads(out)
    assert started["continuous"] is True
    code, out, err = run(capsys, "rounds", "start", "--url", daemon.url)
    assert code == 1
    assert "POST /api/v1/rounds: 409 conflict:" in err
    code, out, _ = run(capsys, "rounds", "stop", "--url", daemon.url)
    assert code == 0
    assert out.startswith(f"round {started['id']} ")
    daemon.wait_for("/health", lambda h: h["round"] is None)
    code, _, err = run(capsys, "rounds", "start", "--polls", "0", "--url", daemon.url)
    assert code == 1
    assert "422 invalid_request: polls:" in err


def test_calibration_set_show_and_a_bad_file(
    daemon: Daemon, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    good = tmp_path / "cal.toml"
    good.write_text(
        "[calibration]\nunit = 'dbm'\na = -27.5\nb = 1.0\nc = -41.0\nsigma_db = 4.25\n", encoding="utf-8"
    )
    code, out, _ = run(capsys, "calibration", "set", str(good), "--url", daemon.url)
    assert code == 0
    assert "unit    dbm (dBm)" in out
    assert "sigma   4.25 dB" in out
    assert daemon.get("/calibration")["a"] == -27.5
    code, out, _ = run(capsys, "calibration", "show", "--json", "--url", daemon.url)
    assert json.loads(out)["c"] == -41.0
    bad = tmp_path / "bad.toml"
    bad.write_text("[calibration]\nunit = 'dbm'\na = 'steep'\n", encoding="utf-8")
    code, _, err = run(capsys, "calibration", "set", str(bad), "--url", daemon.url)
    assert code == 2
    assert str(bad) in err
    assert "a" in err
    assert daemon.get("/calibration")["a"] == -27.5  # nothing was sent
    code, out, _ = run(capsys, "calibration", "show", "--url", daemon.url)
    assert "source  stored" in out
    # Reset: back to the scenario's own (paper-exp1 reads raw ADC values).
    code, out, _ = run(capsys, "calibration", "reset", "--url", daemon.url)
    assert code == 0
    assert "unit    adc (ADC counts)" in out
    assert "sigma   20.92 ADC counts" in out
    assert "source  scenario (paper-exp1)" in out
    assert daemon.get("/calibration")["unit"] == "adc"


def test_positions_watch_on_a_terminal_redraws_a_table(daemon: Daemon) -> None:
    leader, follower = pty.openpty()
    proc = subprocess.Popen(
        [sys.executable, "-m", "snapd.cli", "positions", "--watch", "--count", "1", "--url", daemon.url],
        cwd=REPO,
        stdout=follower,
        stderr=subprocess.PIPE,
    )
    os.close(follower)
    seen = b""
    try:
        deadline = time.monotonic() + scaled(60)
        while time.monotonic() < deadline:
            ready, _, _ = select.select([leader], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(leader, 4096)
                except OSError:
                    break  # the child closed the terminal
                if not chunk:
                    break
                seen += chunk
            elif proc.poll() is not None:
                break
        assert proc.wait(timeout=scaled(30)) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        kill(proc)
        os.close(leader)
        if proc.stderr:
            proc.stderr.close()
    text = seen.decode()
    assert text.startswith("\x1b[H\x1b[2J")
    assert "positions of round" in text
    assert "semi_major_m" in text


def test_the_token_from_option_environment_or_configuration(
    token_daemon: Daemon, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code, _, err = run(capsys, "rounds", "start", "--url", token_daemon.url)
    assert code == 1
    assert "401 it needs the API token: pass --token" in err
    code, _, err = run(capsys, "rounds", "start", "--url", token_daemon.url, "--token", "wrong")
    assert code == 1
    assert "401 the token was refused" in err
    code, out, _ = run(capsys, "rounds", "start", "--polls", "2", "--url", token_daemon.url, "--token", TOKEN)
    assert code == 0, out
    number = out.split()[1]
    token_daemon.wait_for(f"/rounds/{number}", lambda r: r["state"] in ("complete", "failed"))
    # The configuration file: its [http] listen and api_token, no --url and no --token.
    config = tmp_path / "snapd.toml"
    config.write_text(
        f"[http]\nlisten = '127.0.0.1:{token_daemon.port}'\napi_token = '{TOKEN}'\n", encoding="utf-8"
    )
    code, out, _ = run(capsys, "rounds", "start", "--polls", "2", "--config", str(config))
    assert code == 0, out
    number = out.split()[1]
    token_daemon.wait_for(f"/rounds/{number}", lambda r: r["state"] in ("complete", "failed"))
    # The environment, as snapd run reads it.
    monkeypatch.setenv("SNAPD_HTTP__LISTEN", f"127.0.0.1:{token_daemon.port}")
    monkeypatch.setenv("SNAPD_HTTP__API_TOKEN", TOKEN)
    code, out, _ = run(capsys, "rounds", "start", "--polls", "2")
    assert code == 0, out
    number = out.split()[1]
    token_daemon.wait_for(f"/rounds/{number}", lambda r: r["state"] in ("complete", "failed"))
    code, out, _ = run(capsys, "calibration", "show")
    assert code == 0
    assert "model" in out


def test_a_bad_configuration_is_exit_78_naming_the_key(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = tmp_path / "snapd.toml"
    config.write_text("[http]\nlisten = 'nowhere'\n", encoding="utf-8")
    code, _, err = run(capsys, "status", "--config", str(config))
    assert code == 78
    assert "http.listen" in err


async def test_reset_on_a_daemon_without_delete_says_so(
    aiohttp_server: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """An older daemon answers DELETE /api/v1/calibration with 405 (as snapd's router does)."""
    from aiohttp import web

    async def refuse(request: web.Request) -> web.Response:
        body = {"error": "method_not_allowed", "detail": "DELETE is not allowed on /api/v1/calibration"}
        return web.json_response(body, status=405, headers={"Allow": "GET,PUT"})

    app = web.Application()
    app.router.add_route("DELETE", "/api/v1/calibration", refuse)
    server = await aiohttp_server(app, host="127.0.0.1")
    url = f"http://127.0.0.1:{server.port}"
    code = await asyncio.to_thread(main, ["calibration", "reset", "--url", url])
    out, err = capsys.readouterr()
    assert code == 1
    assert out == ""
    assert err == (
        f"snapd calibration: the daemon at {url} cannot reset its calibration (DELETE /api/v1/calibration:"
        " 405, an older snapd): set one with snapd calibration set FILE\n"
    )


@pytest.mark.timeout(480)
def test_a_watch_outlives_a_restart_of_the_daemon(tmp_path: Path) -> None:
    """`snapd positions --watch --json`: the daemon restarts under it (its events cannot be
    replayed: a reset), and the watch goes on with the new process's positions. The watch waits
    for the second daemon as long as this test does (a loaded machine starts it slowly)."""
    first = Daemon(tmp_path)
    watch: subprocess.Popen[str] | None = None
    try:
        first.wait_for("/health", lambda h: h["nodes"] >= 5)
        watch = subprocess.Popen(
            [
                *[sys.executable, "-m", "snapd.cli", "positions", "--watch", "--json", "--url", first.url],
                *["--reconnect-for", f"{scaled(180):g}"],
            ],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert watch.stdout is not None
        assert json.loads(watch.stdout.readline())["stage"] == "none"  # the state at the start
        kill(first.proc, signal.SIGTERM)
        second = Daemon(tmp_path, port=first.port)
        try:
            second.wait_for("/health", lambda h: h["nodes"] >= 5, timeout_s=scaled(180))
            request = urllib.request.Request(
                second.url + "/api/v1/rounds",
                data=b'{"polls": 2}',
                headers={"Content-Type": "application/json"},
                method="POST",
            )
            with urllib.request.urlopen(request, timeout=scaled(10)) as resp:
                assert resp.status == 202
            # The watch reads the new state (after the reset) and then the round's positions.
            deadline = time.monotonic() + scaled(120)
            stages: list[str] = []
            while "streaming" not in stages and "final" not in stages and time.monotonic() < deadline:
                line = watch.stdout.readline()
                if not line:
                    break
                stages.append(json.loads(line)["stage"])
            assert "streaming" in stages or "final" in stages, stages
        finally:
            kill(second.proc, signal.SIGTERM)
    finally:
        kill(first.proc, signal.SIGTERM)
        if watch is not None:
            kill(watch, signal.SIGTERM)
            for stream in (watch.stdout, watch.stderr):
                if stream is not None:
                    stream.close()


def test_the_positions_table_gives_each_second_place() -> None:
    # Sensor 3 has a mirror place (the frame's reflection open); sensor 1, on the axis, has one place.
    doc: dict[str, Any] = {
        "frame": "relative",
        "stage": "final",
        "round": 4,
        "updated_at": None,
        "reflection_p": 0.21,
        "nodes": [
            {"id": 1, "x": 0.0, "y": 0.0, "cov": [[0.0, 0.0], [0.0, 0.0]], "localizable": True, "flags": []},
            {
                "id": 3,
                "x": 4.19,
                "y": 1.22,
                "cov": [[1.0, 0.2], [0.2, 0.5]],
                "localizable": True,
                "flags": ["flip_ambiguous"],
                "mirror": {"x": 4.19, "y": -1.22, "cov": [[1.0, -0.2], [-0.2, 0.5]], "p": 0.21},
            },
        ],
    }
    lines = positions_cli.render(doc).splitlines()
    assert lines[1].split()[-3:] == ["mirror_x_m", "mirror_y_m", "mirror_p"]
    assert lines[2].split()[-3:] == ["-", "-", "-"]
    assert lines[3].split()[-3:] == ["4.19", "-1.22", "0.21"]
    assert lines[4].startswith("mirror: the mirror image of the layout fits the readings nearly as well")
    del doc["nodes"][1]["mirror"]
    assert "mirror:" not in positions_cli.render(doc)
