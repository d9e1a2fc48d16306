"""Configuration: the example file, defaults, overrides, and errors that name the key."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from snapd.config import Settings, is_loopback, load_settings, resolve_state_dir, split_listen
from snapd.errors import EXIT_CONFIG, ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "config" / "snapd.toml"
_COMMENTED_KEY = re.compile(r"^# ([a-z_]+ = .*)$")


def _uncommented_example() -> str:
    """The example with every documented ``# key = default`` line made live."""
    lines = EXAMPLE.read_text(encoding="utf-8").splitlines()
    return "\n".join(m.group(1) if (m := _COMMENTED_KEY.match(line)) else line for line in lines)


def test_the_example_parses_to_the_defaults() -> None:
    assert load_settings(EXAMPLE, env={}) == Settings()


def test_the_example_documents_every_key_with_its_default() -> None:
    documented = tomllib.loads(_uncommented_example())
    assert documented == Settings().model_dump()


def test_no_file_means_the_defaults() -> None:
    settings = load_settings(None, env={})
    assert settings.http.host == "127.0.0.1"
    assert settings.http.port == 8080
    assert settings.serial.url == ""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "snapd.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_file_values_are_read(tmp_path: Path) -> None:
    path = _write(tmp_path, '[serial]\nurl = "/dev/ttyUSB0"\nack_timeout_s = 0.5\n[round]\npolls = 7\n')
    settings = load_settings(path, env={})
    assert (settings.serial.url, settings.serial.ack_timeout_s, settings.round.polls) == (
        "/dev/ttyUSB0",
        0.5,
        7,
    )


def test_environment_overrides_the_file_and_the_command_line_overrides_both(tmp_path: Path) -> None:
    path = _write(tmp_path, "[round]\npolls = 7\n[serial]\nbaudrate = 9600\n")
    env = {"SNAPD_ROUND__POLLS": "9", "SNAPD_SERIAL__BAUDRATE": "115200", "SNAPD_DEBUG": "1", "HOME": "/x"}
    settings = load_settings(path, env=env, overrides={"round.polls": 11})
    assert settings.round.polls == 11
    assert settings.serial.baudrate == 115200


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ('[http]\nlisten = "nonsense"\n', r"snapd\.toml: http\.listen: 'nonsense' is not HOST:PORT"),
        ('[http]\nlisten = "0.0.0.0:8080"\n', r"snapd\.toml: http\.listen: 0\.0\.0\.0 is not a loopback"),
        ("[serial]\nack_timeout_s = -1\n", r"snapd\.toml: serial\.ack_timeout_s: .*greater than 0"),
        ("[serial]\nbogus = 1\n", r"snapd\.toml: serial\.bogus: unknown setting"),
        ("[nope]\nx = 1\n", r"snapd\.toml: nope: unknown setting"),
        ("[round]\npolls = 'many'\n", r"snapd\.toml: round\.polls: .*integer.*'many'"),
        ("[round]\ntx_power = 300\n", r"snapd\.toml: round\.tx_power: .*less than or equal to 255"),
        ("[round]\nchannels = [26, 11, 26]\n", r"snapd\.toml: round\.channels: channel 26 appears twice"),
        (
            "[serial]\nreconnect_min_s = 20\n",
            r"snapd\.toml: serial: reconnect_min_s \(20\.0\) is above reconnect_max_s",
        ),
        ("[log]\nlevel = 'loud'\n", r"snapd\.toml: log\.level: .*'trace', 'debug'"),
        ('[serial]\nurl = "a"\nurl = "b"\n', r"snapd\.toml:3: not valid TOML: "),
        ("[serial\n", r"snapd\.toml:1: not valid TOML: "),
    ],
)
def test_a_bad_file_names_the_key(tmp_path: Path, text: str, expected: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=expected) as info:
        load_settings(path, env={})
    assert info.value.exit_code == EXIT_CONFIG


def test_a_token_allows_a_public_address(tmp_path: Path) -> None:
    path = _write(tmp_path, '[http]\napi_token = "s3cret"\nlisten = "0.0.0.0:8080"\n')
    assert load_settings(path, env={}).http.host == "0.0.0.0"


def test_the_token_can_come_from_a_file(tmp_path: Path) -> None:
    secret = tmp_path / "token"
    secret.write_text("from-file\n", encoding="utf-8")
    overrides = {"http.api_token_file": str(secret), "http.listen": "0.0.0.0:8080"}
    assert load_settings(None, env={}, overrides=overrides).http.api_token == "from-file"
    # An explicit token wins over the file.
    both = load_settings(None, env={"SNAPD_HTTP__API_TOKEN": "given"}, overrides=overrides)
    assert both.http.api_token == "given"
    secret.write_text("  \n", encoding="utf-8")
    with pytest.raises(
        ConfigError, match=r"^command line: http\.api_token: http\.api_token_file .* is empty"
    ):
        load_settings(None, env={}, overrides=overrides)
    with pytest.raises(ConfigError, match=r"cannot read http\.api_token_file .*: No such file"):
        load_settings(None, env={}, overrides={"http.api_token_file": str(tmp_path / "absent")})


def test_a_bad_environment_value_names_the_variable() -> None:
    with pytest.raises(ConfigError, match=r"^SNAPD_SERIAL__BAUDRATE: serial\.baudrate: "):
        load_settings(None, env={"SNAPD_SERIAL__BAUDRATE": "fast"})
    with pytest.raises(ConfigError, match=r"^SNAPD_SERIAL__COLOUR: serial\.colour: unknown setting"):
        load_settings(None, env={"SNAPD_SERIAL__COLOUR": "red"})
    with pytest.raises(ConfigError, match=r"^SNAPD_WHAT__EVER: 'what\.ever' is not a setting"):
        load_settings(None, env={"SNAPD_WHAT__EVER": "1"})


@pytest.mark.parametrize("value", ["26,11,16", "26 11 16", "[26, 11, 16]"])
def test_the_channels_can_come_from_the_environment(value: str) -> None:
    settings = load_settings(None, env={"SNAPD_ROUND__CHANNELS": value})
    assert settings.round.channels == [26, 11, 16]


def test_bad_channels_from_the_environment_name_the_variable() -> None:
    with pytest.raises(
        ConfigError, match=r"^SNAPD_ROUND__CHANNELS: round\.channels: must be a list of channels"
    ):
        load_settings(None, env={"SNAPD_ROUND__CHANNELS": "26,eleven"})
    with pytest.raises(
        ConfigError, match=r"^SNAPD_ROUND__CHANNELS: round\.channels: channel 26 appears twice"
    ):
        load_settings(None, env={"SNAPD_ROUND__CHANNELS": "26,26"})


def test_a_bad_command_line_value_says_so() -> None:
    with pytest.raises(ConfigError, match=r"^command line: http\.listen: 10\.1\.2\.3 is not a loopback"):
        load_settings(None, env={}, overrides={"http.listen": "10.1.2.3:80"})


def test_a_missing_or_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"no such configuration file"):
        load_settings(tmp_path / "absent.toml", env={})
    with pytest.raises(ConfigError, match=r"is a directory"):
        load_settings(tmp_path, env={})
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"# caf\xe9\n")
    with pytest.raises(ConfigError, match=r"not UTF-8"):
        load_settings(bad, env={})


@pytest.mark.parametrize(
    ("listen", "host", "port"),
    [("127.0.0.1:80", "127.0.0.1", 80), ("[::1]:8080", "::1", 8080), ("localhost:0", "localhost", 0)],
)
def test_split_listen(listen: str, host: str, port: int) -> None:
    assert split_listen(listen) == (host, port)


@pytest.mark.parametrize("listen", ["127.0.0.1", ":80", "[::1]", "host:99999", "a b:1", "::1:80"])
def test_split_listen_rejects(listen: str) -> None:
    with pytest.raises(ValueError, match=r"HOST:PORT|not in 0\.\.65535"):
        split_listen(listen)


def test_loopback() -> None:
    assert [is_loopback(h) for h in ("localhost", "127.0.0.2", "::1")] == [True] * 3
    assert [is_loopback(h) for h in ("0.0.0.0", "::", "example.org")] == [False] * 3


def test_state_dir_resolution(tmp_path: Path) -> None:
    defaults = Settings()
    assert resolve_state_dir(defaults, {"STATE_DIRECTORY": "/var/lib/wsn-snapd"}) == Path(
        "/var/lib/wsn-snapd"
    )
    assert resolve_state_dir(defaults, {"XDG_STATE_HOME": str(tmp_path)}) == tmp_path / "snapd"
    chosen = load_settings(None, env={"SNAPD_STORE__STATE_DIR": str(tmp_path)})
    assert resolve_state_dir(chosen, {"STATE_DIRECTORY": "/elsewhere"}) == tmp_path
