"""Scenario files: every built-in loads, bad files are named by file, key and problem; sim:// URLs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from snapd.errors import ConfigError, InputFileError
from snapd.sim import builtin_scenarios, load_scenario, parse_sim_url
from snapd.sim.faults import Biased, Dead

REPO = Path(__file__).resolve().parents[2]

GOOD = """
[scenario]
name = "tiny"
relay = 1

[[nodes]]
id = 1
x = 0.0
y = 0.0

[[nodes]]
id = 2
x = 3.0
y = 4.0

[calibration]
a = -25.0
c = -50.0
"""


def test_the_required_scenarios_are_built_in() -> None:
    names = builtin_scenarios()
    assert {"paper-exp1", "paper-exp2", "office", "hall", "mobile", "field"} <= set(names)


@pytest.mark.parametrize("name", ["paper-exp1", "paper-exp2", "office", "hall", "mobile"])
def test_every_protocol_scenario_loads_with_its_calibration(name: str) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert not sc.offline
    assert sc.relay in sc.node_ids
    assert sc.calibration.unit == ("adc" if sc.rssi_kind == "adc" else "dbm")
    assert sorted(sc.node_ids) == list(range(1, len(sc.nodes) + 1))


def test_the_paper_scenarios_match_the_paper() -> None:
    for name, (w, h) in (("paper-exp1", (6.0, 7.0)), ("paper-exp2", (7.0, 14.0))):
        sc = load_scenario(name)
        assert len(sc.nodes) == 5
        assert all(0 <= n.x <= w and 0 <= n.y <= h for n in sc.nodes)
        assert sc.rssi_kind == "adc"
        assert any(isinstance(f, Biased) and f.node == 5 and f.tx_offset_db > 3 for f in sc.faults)


def test_the_hall_has_about_a_hundred_sensors_and_walls() -> None:
    sc = load_scenario("hall")
    assert 90 <= len(sc.nodes) <= 110
    assert sc.radio.walls


def test_the_field_is_large_and_offline() -> None:
    sc = load_scenario("field")
    assert sc.offline
    assert len(sc.nodes) >= 1000
    pts = [(n.x, n.y) for n in sc.nodes[:200]]
    gaps = [math.dist(p, q) for k, p in enumerate(pts) for q in pts[k + 1 :]]
    assert min(gaps) >= 2.0


def test_config_scenarios_is_the_packaged_directory() -> None:
    link = REPO / "config" / "scenarios"
    assert link.is_symlink()
    assert link.resolve() == (REPO / "snapd" / "data" / "scenarios").resolve()


def test_a_scenario_file_by_path(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(GOOD, encoding="utf-8")
    sc = load_scenario(path)
    assert sc.truth() == {1: (0.0, 0.0), 2: (3.0, 4.0)}
    assert sc.calibration.a == -25.0
    assert sc.source == str(path)


@pytest.mark.parametrize(
    ("edit", "field", "problem"),
    [
        (("relay = 1", "relay = 7"), "scenario.relay", "not among the nodes"),
        (("relay = 1", 'relay = "one"'), "scenario.relay", "whole number"),
        (('name = "tiny"', 'name = "tiny"\ncolour = 3'), "scenario", "unknown key(s) colour"),
        (("x = 3.0", 'x = "far"'), "nodes[1].x", "finite number"),
        (("x = 3.0", ""), "nodes[1].x", "is required"),
        (("[calibration]", "[[radio.walls]]\nx1 = 0.0\n\n[calibration]"), "radio.walls[0].y1", "is required"),
        (
            ("[calibration]", '[[faults]]\nkind = "dead"\nnode = 2\nwhen = 3\n\n[calibration]'),
            "faults[0]",
            "when",
        ),
        (("[calibration]", '[[faults]]\nkind = "dead"\nnode = 9\n\n[calibration]'), "faults", "sensor 9"),
        (("[calibration]", '[[faults]]\nkind = "melted"\n\n[calibration]'), "faults[0].kind", "melted"),
        (
            ("[calibration]", '[[faults]]\nkind = "dies"\nnode = 2\n\n[calibration]'),
            "faults[0].at_s",
            "required",
        ),
        (("[calibration]", "[radio]\nn_p = -2.0\n\n[calibration]"), "radio.n_p", "outside"),
        (("a = -25.0", "a = 0.0"), "calibration.a", "does not depend on distance"),
        (("[calibration]\na = -25.0\nc = -50.0", ""), "calibration", "no [calibration] table"),
    ],
)
def test_a_bad_scenario_names_file_key_and_problem(
    tmp_path: Path, edit: tuple[str, str], field: str, problem: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(*edit), encoding="utf-8")
    with pytest.raises(InputFileError) as err:
        load_scenario(path)
    message = str(err.value)
    assert str(path) in message
    assert err.value.field == field
    assert problem in message


def test_not_toml_and_missing_files_are_named(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    path.write_text("[scenario\n", encoding="utf-8")
    with pytest.raises(InputFileError, match="not valid TOML"):
        load_scenario(path)
    with pytest.raises(InputFileError, match="no such file"):
        load_scenario(tmp_path / "absent.toml")
    with pytest.raises(InputFileError, match="no such scenario"):
        load_scenario("atlantis")


def test_a_dead_fault_parses() -> None:
    sc = load_scenario("office")
    assert any(isinstance(f, Dead) for f in sc.faults)


def test_sim_urls() -> None:
    url = parse_sim_url("sim://paper-exp1?time_scale=20&seed=3")
    assert (url.scenario, url.time_scale, url.seed, url.baudrate) == ("paper-exp1", 20.0, 3, None)
    assert parse_sim_url("sim://").scenario == "paper-exp1"
    with pytest.raises(ConfigError, match="unknown option 'speed'"):
        parse_sim_url("sim://office?speed=2")
    with pytest.raises(ConfigError, match="time_scale"):
        parse_sim_url("sim://office?time_scale=-1")
    with pytest.raises(ConfigError, match="sim://office\\?seed=x"):
        parse_sim_url("sim://office?seed=x")


def test_moving_sensors_have_truth_over_time() -> None:
    sc = load_scenario("mobile")
    walker = next(n for n in sc.nodes if n.path and n.loop)
    assert walker.position(0.0) != walker.position(60.0)
    assert walker.position(0.0) == pytest.approx(walker.position(walker.path[-1][0]))
    rows = sc.truth_rows(step_s=10.0)
    assert all(r.t is not None for r in rows)
    assert len({r.t for r in rows if r.id == walker.id}) > 10


def test_the_hall_relay_hears_everyone_but_not_every_pair_hears_each_other() -> None:
    import numpy as np

    from snapd.sim.radio import wall_loss_db

    sc = load_scenario("hall")
    prm = sc.radio
    pos = np.array([[n.x, n.y] for n in sc.nodes])
    relay = pos[sc.node_ids.index(sc.relay)]

    def margin(p: np.ndarray, q: np.ndarray) -> np.ndarray:
        d = np.maximum(np.hypot(*(p - q).T), 0.1)
        margin_db: np.ndarray = prm.p0_dbm - 10 * prm.n_p * np.log10(d) - wall_loss_db(p, q, prm.walls)
        margin_db -= prm.sensitivity_dbm
        return margin_db

    to_relay = margin(np.repeat(relay[None, :], len(pos), axis=0), pos)
    assert to_relay.min() > 3 * prm.static_sigma_db
    i, j = np.triu_indices(len(pos), 1)
    pairs = margin(pos[i], pos[j])
    assert 0.05 < (pairs < 0).mean() < 0.5


def test_a_built_in_name_wins_over_a_folder_of_that_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # `snapd run --serial sim://hall` from a folder holding anything named "hall" used to fail
    # with "hall: cannot read it: [Errno 21] Is a directory".
    monkeypatch.chdir(tmp_path)
    (tmp_path / "hall").mkdir()
    (tmp_path / "office").write_text("not a scenario", encoding="utf-8")
    assert load_scenario("hall").name == "hall"
    assert load_scenario("office").name == "office"
    assert parse_sim_url("sim://hall").scenario == "hall"
    # A path is a path: a "/" or a .toml ending.
    with pytest.raises(InputFileError, match="hall"):
        load_scenario("./hall")
    builtin = Path(load_scenario("paper-exp1").source).read_text(encoding="utf-8")
    (tmp_path / "mine.toml").write_text(builtin, encoding="utf-8")
    (tmp_path / "mine").write_text(builtin, encoding="utf-8")
    assert load_scenario("mine.toml").name == load_scenario("mine").name == "paper-exp1"
