"""One estimator configuration: ``[estimator]``, ``snapd locate``'s and ``snapd run``'s flags and
``LocateOptions`` agree on every name, every value set and every default."""

from __future__ import annotations

import argparse
import dataclasses
import re
import typing
from pathlib import Path

import pytest

from snapd.cli import solver_flags
from snapd.cli.main import build_parser
from snapd.config import (
    LOCATE_SETTINGS,
    NO_VALUE,
    VALUE_PARSERS,
    EstimatorSettings,
    Settings,
    load_settings,
)
from snapd.daemon.worker import recursive_options
from snapd.errors import ConfigError
from snapd.estimator import HUBER_K, LocateOptions

NOT_EXPOSED = {"covariance", "max_iterations", "seed"}
"""LocateOptions fields that are not settings: computing costs and reproducibility, not choices.
A new LocateOptions field fails ``test_every_locate_option_is_a_setting`` until it is put in
LOCATE_SETTINGS (and so in [estimator] and on the command line) or here."""

HINTS = typing.get_type_hints(LocateOptions)


def _choices(name: str) -> tuple[object, ...] | None:
    """The value set of a LocateOptions field when it is a Literal, else None."""
    hint = HINTS[name]
    return typing.get_args(hint) if typing.get_origin(hint) is typing.Literal else None


def _flags(command: str) -> dict[str, argparse.Action]:
    parser = build_parser(only=command)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices[command]._actions}


def test_every_locate_option_is_a_setting() -> None:
    fields = {f.name for f in dataclasses.fields(LocateOptions)}
    assert set(LOCATE_SETTINGS) == fields - NOT_EXPOSED
    assert set(LOCATE_SETTINGS) <= set(EstimatorSettings.model_fields)
    # Each is a choice (a Literal) or has its parser, shared by the settings and the flags.
    assert {n for n in LOCATE_SETTINGS if _choices(n) is None} == set(VALUE_PARSERS)


def test_the_defaults_are_locate_options_own() -> None:
    assert EstimatorSettings().locate_options() == LocateOptions()
    assert Settings().estimator.locate_options() == LocateOptions()
    for name in LOCATE_SETTINGS:
        default = getattr(LocateOptions(), name)
        assert getattr(EstimatorSettings(), name) == (NO_VALUE[name] if default is None else default), name


@pytest.mark.parametrize("name", [n for n in LOCATE_SETTINGS if _choices(n) is not None])
def test_the_value_sets_agree(name: str) -> None:
    choices = _choices(name)
    assert typing.get_args(EstimatorSettings.model_fields[name].annotation) == choices
    for command in ("locate", "run"):
        assert tuple(_flags(command)[name].choices or ()) == choices, (command, name)
    for value in choices or ():
        settings = EstimatorSettings.model_validate({name: value})
        assert getattr(settings.locate_options(), name) == value
    with pytest.raises(ConfigError, match=rf"estimator\.{name}: Input should be"):
        load_settings(None, env={}, overrides={f"estimator.{name}": "no-such-choice"})


def test_none_is_spelled_the_same_everywhere() -> None:
    optional = {n for n in LOCATE_SETTINGS if type(None) in typing.get_args(HINTS[n])}
    assert optional == set(NO_VALUE)
    for name, word in NO_VALUE.items():
        assert getattr(EstimatorSettings.model_validate({name: word}).locate_options(), name) is None
        env = {f"SNAPD_ESTIMATOR__{name.upper()}": word.upper()}
        assert getattr(load_settings(None, env=env).estimator.locate_options(), name) is None


@pytest.mark.parametrize("command", ["locate", "run"])
def test_every_setting_is_a_flag_of_the_same_name(command: str) -> None:
    flags = _flags(command)
    for name in LOCATE_SETTINGS:
        action = flags[name]
        assert action.option_strings == ["--" + name.replace("_", "-")]
        # Not given: the configuration decides, and its default is LocateOptions'.
        assert action.default is None
        default = getattr(EstimatorSettings(), name)
        assert f"(default: {default})" in (action.help or ""), name


def test_flags_parse_to_the_settings_values() -> None:
    argv = [
        "locate",
        "m.csv",
        "--start=mds",
        "--solver=ranges",
        "--bidirectional=separate",
        "--frame=relative",
        "--offsets=on",
        "--shadowing=power",
        "--huber-k=none",
        "--offset-sigma-db=2.5",
        "--anchor-sigma-m=0.2",
        "--first-readings=5",
    ]
    args = build_parser(only="locate").parse_args(argv)
    options = load_settings(None, env={}, overrides=solver_flags.overrides(args)).estimator.locate_options()
    assert options == LocateOptions(
        start="mds",
        solver="ranges",
        bidirectional="separate",
        frame="relative",
        offsets="on",
        shadowing="power",
        huber_k=None,
        offset_sigma_db=2.5,
        anchor_sigma_m=0.2,
        first_readings=5,
    )


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--huber-k", "0", 'must be a positive number or "none"'),
        ("--huber-k", "huge", 'must be a positive number or "none"'),
        ("--first-readings", "2.5", 'a whole number of readings \\(1 or more\\) or "all"'),
        ("--first-readings", "0", 'a whole number of readings \\(1 or more\\) or "all"'),
        ("--offset-sigma-db", "-1", "must be a positive number"),
        ("--anchor-sigma-m", "nan", "must be a positive number"),
        ("--start", "best", "invalid choice: 'best'"),
    ],
)
def test_a_bad_flag_is_a_usage_error_naming_it(
    flag: str, value: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        build_parser(only="locate").parse_args(["locate", "m.csv", flag, value])
    assert exit_info.value.code == 2
    assert re.search(rf"argument {flag}: .*{message}", capsys.readouterr().err)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("huber_k = -1.0", 'estimator.huber_k: must be a positive number or "none"'),
        ('first_readings = "some"', "estimator.first_readings: must be a whole number of readings"),
        ("offset_sigma_db = 0", "estimator.offset_sigma_db: must be a positive number, not 0"),
        ('loss = "linear"', "estimator.loss: no longer a setting: use estimator.huber_k"),
        ("node_offsets = false", "estimator.node_offsets: no longer a setting: use estimator.offsets"),
        (
            'bidirectional = "pool"',
            "estimator.bidirectional: Input should be 'average', 'merge' or 'separate'",
        ),
    ],
)
def test_a_bad_setting_names_the_key(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "snapd.toml"
    path.write_text(f"[estimator]\n{text}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_settings(path, env={})
    assert str(err.value).startswith(f"{path}: {expected}")


def test_a_renamed_setting_in_the_environment_names_the_variable() -> None:
    with pytest.raises(ConfigError, match=r"^SNAPD_ESTIMATOR__LOSS: estimator\.loss: no longer a setting"):
        load_settings(None, env={"SNAPD_ESTIMATOR__LOSS": "huber"})


def test_the_recursive_estimator_follows_the_same_settings() -> None:
    default = recursive_options(EstimatorSettings())
    batch = EstimatorSettings().locate_options()
    assert (default.huber_k, default.offsets, default.anchor_sigma_m) == (
        batch.huber_k,
        batch.offsets,
        batch.anchor_sigma_m,
    )
    assert default.huber_k == HUBER_K
    assert default.link_mode == "merge"  # average: one link per pair
    plain = recursive_options(
        EstimatorSettings(huber_k="none", offsets="off", bidirectional="separate", anchor_sigma_m=0.5)
    )
    assert (plain.huber_k, plain.offsets, plain.link_mode, plain.anchor_sigma_m) == (
        None,
        "off",
        "separate",
        0.5,
    )
    assert recursive_options(EstimatorSettings(bidirectional="merge")).link_mode == "merge"
    assert recursive_options(EstimatorSettings(offsets="on", huber_k=2.0)).offsets == "on"
    assert recursive_options(EstimatorSettings()).offset_sigma_db == batch.offset_sigma_db
    assert recursive_options(EstimatorSettings(offset_sigma_db=1.5)).offset_sigma_db == 1.5
