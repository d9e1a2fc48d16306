"""The daemon's configuration: a TOML file, ``SNAPD_SECTION__KEY`` environment overrides, and
command-line overrides, validated into one frozen ``Settings`` (pydantic).

Precedence, lowest first: the model's defaults, the TOML file, the environment, the command line.
Every error is a ``ConfigError`` (exit 78) naming where the value came from and the setting:
``snapd.toml: http.listen: ...``, ``SNAPD_SERIAL__BAUDRATE: serial.baudrate: ...``, or
``snapd.toml:7: not valid TOML: ...`` for a file that does not parse. Every duration is a float
named ``*_s`` (seconds) or an int named ``*_ms`` where it goes on the wire in milliseconds.
``config/snapd.toml`` documents every key with its default (a test keeps the two in step).
"""

from __future__ import annotations

import ipaddress
import math
import os
import re
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Any, Literal, Self
from urllib.parse import urlsplit

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from snapd.errors import ConfigError
from snapd.estimator import (
    Bidirectional,
    Blend,
    Calibrate,
    Debias,
    ExcessLossMode,
    Frame,
    LocateOptions,
    Offsets,
    Optima,
    Shadowing,
    Solver,
    Start,
)

ENV_PREFIX = "SNAPD_"
ENV_SEPARATOR = "__"
STATE_DIR_NAME = "snapd"

Seconds = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegSeconds = Annotated[float, Field(ge=0, allow_inf_nan=False)]
U8 = Annotated[int, Field(ge=0, le=255)]
U16Ms = Annotated[int, Field(ge=1, le=65535)]


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SerialSettings(_Section):
    url: str = ""  # "" = the embedded simulated network (sim://paper-exp1)
    baudrate: int = Field(default=57600, gt=0)
    group: U8 = 0x22
    ack_timeout_s: Seconds = 0.25
    max_retries: int = Field(default=3, ge=0, le=100)
    reconnect_min_s: Seconds = 0.1
    reconnect_max_s: Seconds = 10.0
    sf_listen: str = ""  # HOST:PORT: serve the relay's packets to TinyOS SerialForwarder clients

    @field_validator("sf_listen")
    @classmethod
    def _sf_listen_form(cls, value: str) -> str:
        if value:
            host, _ = split_listen(value)
            if not is_loopback(host):
                raise ValueError(
                    f"{host} is not a loopback address: the SerialForwarder protocol has no"
                    " authentication and its clients can send to the sensors (forward the port"
                    " over SSH to reach it from elsewhere)"
                )
        return value

    @model_validator(mode="after")
    def _backoff_order(self) -> Self:
        if self.reconnect_min_s > self.reconnect_max_s:
            raise ValueError(
                f"reconnect_min_s ({self.reconnect_min_s}) is above reconnect_max_s ({self.reconnect_max_s})"
            )
        return self


class RelaySettings(_Section):
    answer_timeout_s: Seconds = 1.0
    broadcast_window_s: Seconds = 0.5


class DiscoverySettings(_Section):
    listen_s: Seconds = 2.0
    backoff_ms: U16Ms = 1000
    retry_min_s: Seconds = 1.0
    retry_max_s: Seconds = 30.0

    @model_validator(mode="after")
    def _retry_order(self) -> Self:
        if self.retry_min_s > self.retry_max_s:
            raise ValueError(f"retry_min_s ({self.retry_min_s}) is above retry_max_s ({self.retry_max_s})")
        if self.backoff_ms / 1000.0 > self.listen_s:
            raise ValueError(
                f"backoff_ms ({self.backoff_ms}) is longer than listen_s ({self.listen_s}):"
                " late ANNOUNCEs would be missed"
            )
        return self


def channel_list(value: object) -> object:
    """A list of channels, or one string of them (an environment variable's: ``"26,11"``,
    ``"26 11"`` or ``"[26, 11]"``); anything else is left for the list's own validation."""
    if not isinstance(value, str):
        return value
    words = value.strip().removeprefix("[").removesuffix("]").replace(",", " ").split()
    try:
        return [int(word) for word in words]
    except ValueError:
        raise ValueError(f'must be a list of channels such as [26, 11] or "26,11", not {value!r}') from None


class RoundSettings(_Section):
    polls: int = Field(default=20, ge=1, le=65535)
    give_up: U8 = 5
    tx_power: U8 = 0  # 0 = keep the power each sensor announces (the one its calibration was fit at)
    channel: U8 = 0
    channels: Annotated[list[Annotated[int, Field(ge=1, le=255)]], BeforeValidator(channel_list)] = Field(
        default_factory=list, max_length=64
    )
    poll_interval_ms: U16Ms = 100
    reply_timeout_ms: U16Ms = 50
    active_done_margin_s: NonNegSeconds = 2.0
    set_active_retries: int = Field(default=3, ge=0, le=100)
    busy_retries: int = Field(default=3, ge=0, le=100)
    link_wait_s: NonNegSeconds = 30.0
    continuous_gap_s: NonNegSeconds = 0.0

    @field_validator("channels")
    @classmethod
    def _distinct_channels(cls, value: list[int]) -> list[int]:
        # As POST /api/v1/rounds refuses them: caught here, a start says so (exit 78) instead of
        # every round's start answering 422.
        twice = sorted({c for c in value if value.count(c) > 1})
        if twice:
            raise ValueError(f"channel {twice[0]} appears twice: each channel is measured once a round")
        return value


def canonical_origin(text: str) -> str:
    """``scheme://host[:port]`` as a browser writes it in ``Origin`` (lower case, without the
    scheme's default port); ValueError naming what is wrong."""
    try:
        parts = urlsplit(text.strip())
        port = parts.port
    except ValueError:
        raise ValueError(f"{text!r} is not an origin (scheme://host[:port])") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"{text!r} is not an origin: it needs http:// or https:// and a host")
    if parts.path not in ("", "/") or parts.query or parts.fragment or "@" in parts.netloc:
        raise ValueError(f"{text!r} is not an origin: scheme://host[:port] only, no path or user")
    default = 80 if parts.scheme == "http" else 443
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    if port is None or port == default:
        return f"{parts.scheme}://{host}"
    return f"{parts.scheme}://{host}:{port}"


def origin_list(value: object) -> list[str]:
    """A list of origins (or one string of them, comma or space separated: an environment
    variable's), each made canonical."""
    if isinstance(value, str):
        value = value.replace(",", " ").split()
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
        raise ValueError(f'must be a list of origins such as "https://snapd.example", not {value!r}')
    return [canonical_origin(v) for v in value]


class HttpSettings(_Section):
    # The token's fields come first so that the listen validator can see the token.
    api_token_file: str = ""  # read the token from this file (e.g. a systemd credential)
    api_token: str = Field(default="", validate_default=True)  # "" = none: loopback only
    listen: str = "127.0.0.1:8080"
    max_body_bytes: int = Field(default=1_048_576, ge=1024)
    sse_heartbeat_s: Seconds = 15.0
    sse_replay_events: int = Field(default=1000, ge=0, le=100_000)  # kept for clients that reconnect
    # Web origins besides the daemon's own whose pages may change state (a proxy's address).
    allowed_origins: Annotated[list[str], BeforeValidator(origin_list)] = []

    @field_validator("api_token")
    @classmethod
    def _token_from_file(cls, value: str, info: ValidationInfo) -> str:
        path = info.data.get("api_token_file", "")
        if value or not path:
            return value
        try:
            token = Path(path).read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError) as err:
            reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)
            raise ValueError(f"cannot read http.api_token_file {path}: {reason}") from None
        if not token:
            raise ValueError(f"http.api_token_file {path} is empty")
        return token

    @field_validator("listen")
    @classmethod
    def _listen_form(cls, value: str, info: ValidationInfo) -> str:
        host, _ = split_listen(value)
        if not info.data.get("api_token") and not is_loopback(host):
            raise ValueError(f"{host} is not a loopback address: set http.api_token to listen there")
        return value

    @property
    def host(self) -> str:
        return split_listen(self.listen)[0]

    @property
    def port(self) -> int:
        return split_listen(self.listen)[1]


class StoreSettings(_Section):
    state_dir: str = ""  # "" = $STATE_DIRECTORY (systemd), else $XDG_STATE_HOME/snapd
    busy_timeout_s: Seconds = 5.0


LOCATE_DEFAULTS = LocateOptions()
"""The one home of the solver's defaults: ``[estimator]`` and ``snapd locate`` read them here."""

LOCATE_SETTINGS = (
    "start",
    "solver",
    "bidirectional",
    "frame",
    "offsets",
    "shadowing",
    "calibrate",
    "excess_loss",
    "debias",
    "optima",
    "blend",
    "huber_k",
    "offset_sigma_db",
    "anchor_sigma_m",
    "first_readings",
)
"""The ``LocateOptions`` fields that ``[estimator]`` and ``snapd locate`` expose, under their names
(``--huber-k`` on the command line, ``huber_k`` in TOML, ``SNAPD_ESTIMATOR__HUBER_K``)."""

NO_VALUE = {"huber_k": "none", "first_readings": "all"}
"""How a ``None`` of ``LocateOptions`` is spelled in TOML, the environment and on the command line
(TOML has no null): ``huber_k = "none"`` is plain least squares, ``first_readings = "all"``."""

_RENAMED = {
    "estimator.loss": 'estimator.huber_k (a number such as 1.345 for "huber", "none" for "linear")',
    "estimator.node_offsets": 'estimator.offsets ("auto", "on" or "off")',
}
"""Settings of earlier versions and what replaced them (named in the error, exit 78)."""


def huber_k_value(value: object) -> float | Literal["none"]:
    """A Huber threshold: a positive number, or "none" (plain least squares). ValueError otherwise."""
    if isinstance(value, str) and value.strip().lower() == "none":
        return "none"
    number = _number(value, 'a positive number or "none" (plain least squares)')
    if not number > 0.0:
        raise ValueError(f'must be a positive number or "none" (plain least squares), not {value!r}')
    return number


def first_readings_value(value: object) -> int | Literal["all"]:
    """How many first readings of each link the start uses: a whole number >= 1, or "all"."""
    if isinstance(value, str) and value.strip().lower() == "all":
        return "all"
    number = _number(value, 'a whole number of readings (1 or more) or "all"')
    if not number.is_integer() or number < 1:
        raise ValueError(f'must be a whole number of readings (1 or more) or "all", not {value!r}')
    return int(number)


def positive_value(value: object) -> float:
    """A positive finite number (a std in dB or metres). ValueError otherwise."""
    number = _number(value, "a positive number")
    if not number > 0.0:
        raise ValueError(f"must be a positive number, not {value!r}")
    return number


def _number(value: object, wanted: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ValueError(f"must be {wanted}, not {value!r}")
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"must be {wanted}, not {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"must be {wanted}, not {value!r}")
    return number


def _spelled_huber_k(value: float | None) -> float | Literal["none"]:
    return "none" if value is None else value


def _spelled_first_readings(value: int | None) -> int | Literal["all"]:
    return "all" if value is None else value


VALUE_PARSERS: dict[str, Callable[[object], object]] = {
    "huber_k": huber_k_value,
    "first_readings": first_readings_value,
    "offset_sigma_db": positive_value,
    "anchor_sigma_m": positive_value,
}
"""The parsers of the solver settings that are not a choice (the command line's too)."""

HuberK = Annotated[float | Literal["none"], BeforeValidator(huber_k_value)]
FirstReadings = Annotated[int | Literal["all"], BeforeValidator(first_readings_value)]
PositiveStd = Annotated[float, BeforeValidator(positive_value)]


class EstimatorSettings(_Section):
    calibration: str = ""  # a calibration TOML; "" = the one stored, else the scenario's or the default
    anchors: str = ""  # a positions CSV of anchors; "" = the ones stored (none: relative frame)
    streaming: bool = True  # feed every sample to the recursive estimator during a round
    # The batch solve's choices: LocateOptions' fields and defaults (``snapd locate``'s flags).
    start: Start = LOCATE_DEFAULTS.start
    solver: Solver = LOCATE_DEFAULTS.solver
    bidirectional: Bidirectional = LOCATE_DEFAULTS.bidirectional
    frame: Frame = LOCATE_DEFAULTS.frame
    offsets: Offsets = LOCATE_DEFAULTS.offsets
    shadowing: Shadowing = LOCATE_DEFAULTS.shadowing
    calibrate: Calibrate = LOCATE_DEFAULTS.calibrate
    excess_loss: ExcessLossMode = LOCATE_DEFAULTS.excess_loss
    debias: Debias = LOCATE_DEFAULTS.debias
    optima: Optima = LOCATE_DEFAULTS.optima
    blend: Blend = LOCATE_DEFAULTS.blend
    huber_k: HuberK = _spelled_huber_k(LOCATE_DEFAULTS.huber_k)
    offset_sigma_db: PositiveStd = LOCATE_DEFAULTS.offset_sigma_db
    anchor_sigma_m: PositiveStd = LOCATE_DEFAULTS.anchor_sigma_m
    first_readings: FirstReadings = _spelled_first_readings(LOCATE_DEFAULTS.first_readings)

    def locate_options(self, *, covariance: bool = True) -> LocateOptions:
        """The batch solve's options: these settings, the rest LocateOptions' defaults."""
        return replace(
            LOCATE_DEFAULTS,
            start=self.start,
            solver=self.solver,
            bidirectional=self.bidirectional,
            frame=self.frame,
            offsets=self.offsets,
            shadowing=self.shadowing,
            calibrate=self.calibrate,
            excess_loss=self.excess_loss,
            debias=self.debias,
            optima=self.optima,
            blend=self.blend,
            huber_k=None if self.huber_k == "none" else self.huber_k,
            offset_sigma_db=self.offset_sigma_db,
            anchor_sigma_m=self.anchor_sigma_m,
            first_readings=None if self.first_readings == "all" else self.first_readings,
            covariance=covariance,
        )


class LogSettings(_Section):
    level: Literal["trace", "debug", "info", "warning", "error"] = "info"
    format: Literal["auto", "journal", "text"] = "auto"  # auto: journal under systemd, else text


class Settings(_Section):
    serial: SerialSettings = SerialSettings()
    relay: RelaySettings = RelaySettings()
    discovery: DiscoverySettings = DiscoverySettings()
    round: RoundSettings = RoundSettings()
    http: HttpSettings = HttpSettings()
    store: StoreSettings = StoreSettings()
    estimator: EstimatorSettings = EstimatorSettings()
    log: LogSettings = LogSettings()


def split_listen(value: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``[IPV6]:PORT`` -> (host, port); ValueError naming what is wrong."""
    match = re.fullmatch(r"\[([0-9A-Fa-f:.]+)\]:(\d{1,5})|([^:\[\]\s]+):(\d{1,5})", value)
    if match is None:
        raise ValueError(f"{value!r} is not HOST:PORT (or [IPV6]:PORT)")
    host = match.group(1) or match.group(3)
    port = int(match.group(2) or match.group(4))
    if not 0 <= port <= 65535:
        raise ValueError(f"port {port} is not in 0..65535")
    return host, port


def is_loopback(host: str) -> bool:
    """True for localhost and loopback IP addresses (a name is not resolved: only 'localhost')."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def resolve_state_dir(settings: Settings, env: Mapping[str, str] | None = None) -> Path:
    """The state directory: the setting, else $STATE_DIRECTORY, else $XDG_STATE_HOME/snapd."""
    env = os.environ if env is None else env
    if settings.store.state_dir:
        return Path(settings.store.state_dir).expanduser()
    systemd_dir = env.get("STATE_DIRECTORY", "")
    if systemd_dir:
        # systemd passes a colon-separated list when the unit names several; ours names one.
        return Path(systemd_dir.split(":")[0])
    xdg = env.get("XDG_STATE_HOME", "")
    base = Path(xdg) if xdg else Path.home() / ".local" / "state"
    return base / STATE_DIR_NAME


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a configuration file") from None
    except PermissionError:
        raise ConfigError(f"{path}: permission denied") from None
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: not UTF-8 text ({err.reason} at byte {err.start})") from None
    except OSError as err:
        raise ConfigError(f"{path}: {err.strerror or err}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        # Python 3.11's error carries the position only in its message: "... (at line 7, column 3)".
        found = re.search(r"\(at line (\d+), column \d+\)", str(err))
        where = f"{path}:{found.group(1)}" if found else str(path)
        message = re.sub(r"\s*\(at line \d+, column \d+\)", "", str(err)) if found else str(err)
        raise ConfigError(f"{where}: not valid TOML: {message}") from None


def _set_dotted(target: dict[str, Any], dotted: str, value: object, source: str) -> None:
    section, _, key = dotted.partition(".")
    fields = Settings.model_fields
    if section not in fields or not key or "." in key:
        raise ConfigError(f"{source}: {dotted!r} is not a setting (SECTION.KEY, e.g. http.listen)")
    table = target.setdefault(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {section} must be a table")
    table[key] = value


def env_overrides(env: Mapping[str, str]) -> dict[str, tuple[str, str]]:
    """``SNAPD_SECTION__KEY=value`` -> {"section.key": (variable name, value)}.

    Values stay strings: pydantic turns "115200" into an int and "true" into a bool where the
    setting wants one. Variables without the ``__`` separator (``SNAPD_DEBUG``) are not settings.
    """
    out: dict[str, tuple[str, str]] = {}
    for name, value in env.items():
        if not name.startswith(ENV_PREFIX) or ENV_SEPARATOR not in name:
            continue
        section, _, key = name[len(ENV_PREFIX) :].partition(ENV_SEPARATOR)
        out[f"{section.lower()}.{key.lower()}"] = (name, value)
    return out


def load_settings(
    path: str | Path | None = None,
    *,
    env: Mapping[str, str] | None = None,
    overrides: Mapping[str, object] | None = None,
) -> Settings:
    """Settings from the file (or none), then ``SNAPD_...`` variables, then ``overrides``
    (dotted keys such as ``"http.listen"``, from the command line). Raises ConfigError."""
    env = os.environ if env is None else env
    source = str(path) if path is not None else "settings"
    data: dict[str, Any] = _read_toml(Path(path)) if path is not None else {}
    origin: dict[str, str] = {}
    for dotted, (name, value) in env_overrides(env).items():
        _set_dotted(data, dotted, value, name)
        origin[dotted] = name
    for dotted, override in (overrides or {}).items():
        _set_dotted(data, dotted, override, "command line")
        origin[dotted] = "command line"
    for dotted, replacement in _RENAMED.items():
        section, _, key = dotted.partition(".")
        table = data.get(section)
        if isinstance(table, dict) and key in table:
            raise ConfigError(
                f"{origin.get(dotted, source)}: {dotted}: no longer a setting: use {replacement}"
            )
    try:
        return Settings.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_describe(err, source, origin)) from None


def _describe(err: ValidationError, source: str, origin: Mapping[str, str]) -> str:
    first = err.errors()[0]
    dotted = ".".join(str(part) for part in first["loc"])
    # A value derived from another setting (api_token from api_token_file) takes its origin.
    where = origin.get(dotted) or origin.get(f"{dotted}_file") or source
    message = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        message = "unknown setting"
    elif "input" in first and first["input"] != "" and not isinstance(first["input"], dict):
        message += f" (got {first['input']!r})"
    more = len(err.errors()) - 1
    suffix = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{where}: {dotted or 'settings'}: {message}{suffix}"
