"""Which calibration the daemon uses and where it came from: the first log line and health say it.

The real daemon in-process on the embedded simulated network, a real SQLite state directory.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from snapd.config import EstimatorSettings, Settings, load_settings
from snapd.daemon.core import Daemon
from snapd.daemon.inputs import estimator_inputs
from snapd.daemon.runner import first_line
from snapd.domain import Anchor, CalibrationOrigin, CalibrationSource, InvalidRequest
from snapd.estimator import Calibration
from snapd.formats import write_calibration_toml
from snapd.sim import load_scenario
from snapd.sim.scenario import Scenario
from snapd.store.aio import AsyncStore
from snapd.store.database import Store
from tests.e2e.proc import FAST_ENV, free_port

SIM_URL = "sim://paper-exp1?time_scale=20&seed=5"


def _settings(tmp_path: Path, **overrides: object) -> Settings:
    base: dict[str, object] = {
        "serial.url": SIM_URL,
        "http.listen": f"127.0.0.1:{free_port()}",
        "store.state_dir": str(tmp_path / "state"),
    }
    return load_settings(None, env=FAST_ENV, overrides={**base, **overrides})


async def test_health_and_the_first_line_say_scenario_then_stored(tmp_path: Path) -> None:
    announced: list[CalibrationOrigin | None] = []
    d = Daemon(_settings(tmp_path), announce=announced.append)
    await d.start()
    try:
        scenario = CalibrationOrigin(CalibrationSource.SCENARIO, "paper-exp1")
        assert announced == [scenario]
        assert (await d.health()).calibration == scenario
        await d.put_calibration(Calibration(a=-25.0, c=-40.0))
        assert (await d.health()).calibration == CalibrationOrigin(CalibrationSource.STORED)
    finally:
        await d.stop()


async def test_the_order_handed_stored_scenario_default(tmp_path: Path) -> None:
    scenario = load_scenario("paper-exp1")
    path = tmp_path / "cal.toml"
    write_calibration_toml(path, Calibration(a=-21.0, c=-39.0))
    handed = EstimatorSettings(calibration=str(path))
    plain = EstimatorSettings()
    store = await AsyncStore.open(tmp_path / "state")
    try:

        async def origin(s: EstimatorSettings, sc: Scenario | None) -> tuple[CalibrationOrigin, Calibration]:
            calibration, _, sources = await estimator_inputs(s, store, sc)
            return sources.calibration, calibration

        assert await origin(plain, None) == (CalibrationOrigin(CalibrationSource.DEFAULT), Calibration())
        assert await origin(plain, scenario) == (
            CalibrationOrigin(CalibrationSource.SCENARIO, "paper-exp1"),
            scenario.calibration,
        )
        mine = Calibration(a=-25.0, c=-40.0)
        await store.call(Store.set_calibration, mine)
        assert await origin(plain, scenario) == (CalibrationOrigin(CalibrationSource.STORED), mine)
        # A file handed over wins over the stored one, and is named.
        assert await origin(handed, scenario) == (
            CalibrationOrigin(CalibrationSource.HANDED, str(path)),
            Calibration(a=-21.0, c=-39.0),
        )
    finally:
        await store.close()


async def test_a_start_that_fails_early_still_says_what_it_ran_against(tmp_path: Path) -> None:
    bad = tmp_path / "file"
    bad.write_text("not a directory")
    announced: list[CalibrationOrigin | None] = []
    d = Daemon(_settings(tmp_path, **{"store.state_dir": str(bad)}), announce=announced.append)
    with pytest.raises(Exception, match="state_dir"):
        await d.start()
    assert announced == [None]


def test_the_first_line_names_the_calibration_in_use() -> None:
    settings = load_settings(None, env={})
    line = first_line(
        settings, config_path=None, demo=True, calibration=CalibrationOrigin(CalibrationSource.STORED)
    )
    assert "sim://paper-exp1, calibration: stored; continuous rounds start at once" in line
    assert "scenario's calibration" not in line
    handed = CalibrationOrigin(CalibrationSource.HANDED, "/etc/wsn-snapd/cal.toml")
    serial = load_settings(None, env={}, overrides={"serial.url": "/dev/ttyUSB0"})
    assert first_line(serial, config_path=None, calibration=handed).endswith(
        "relay on /dev/ttyUSB0, calibration: handed (/etc/wsn-snapd/cal.toml)"
    )


async def test_the_first_log_line_is_the_first_and_names_the_calibration(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    settings = _settings(tmp_path)

    def announce(origin: CalibrationOrigin | None) -> None:
        logging.getLogger("snapd").info("%s", first_line(settings, config_path=None, calibration=origin))

    with caplog.at_level(logging.INFO, logger="snapd"):
        d = Daemon(settings, announce=announce)
        await d.start()
        await d.stop()
    assert (
        caplog.records[0]
        .getMessage()
        .endswith("relay on sim://paper-exp1?time_scale=20&seed=5, calibration: scenario (paper-exp1)")
    )


async def test_reset_goes_back_to_the_scenarios_and_no_anchors_and_sticks(tmp_path: Path) -> None:
    settings = _settings(tmp_path)
    d = Daemon(settings)
    await d.start()
    try:
        scenario = load_scenario("paper-exp1").calibration
        await d.put_calibration(Calibration(a=-25.0, c=-40.0))
        await d.put_anchors([Anchor(1, 0.0, 0.0), Anchor(2, 6.0, 0.0), Anchor(3, 0.0, 7.0)])
        assert await d.reset_calibration() == scenario
        assert d.tracker.calibration == scenario
        assert (await d.health()).calibration == CalibrationOrigin(CalibrationSource.SCENARIO, "paper-exp1")
        assert await d.reset_anchors() == []
        assert d.tracker.anchors == {}
        # nonsense is refused before anything changes
        with pytest.raises(InvalidRequest, match=r"calibration\.a: must be negative in dbm"):
            await d.put_calibration(Calibration(unit="dbm", a=5.0))
        with pytest.raises(InvalidRequest, match="sensors 1 and 2 are both at"):
            await d.put_anchors([Anchor(1, 0.0, 0.0), Anchor(2, 0.0, 0.0), Anchor(3, 0.0, 0.0)])
        assert d.tracker.calibration == scenario
    finally:
        await d.stop()
    # and the next start finds nothing stored
    store = await AsyncStore.open(tmp_path / "state")
    try:
        assert await store.call(Store.get_calibration) is None
        assert await store.call(Store.get_anchors) == []
    finally:
        await store.close()


async def test_nonsense_stored_by_an_older_snapd_is_left_unused(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    store = await AsyncStore.open(tmp_path / "state")
    try:
        # What PUT accepted before: RSSI rising with distance in dBm, three anchors at one point.
        await store.call(
            Store._set_meta, "calibration", '{"unit":"dbm","a":5.0,"b":1.0,"c":-37.7,"sigma_db":3.9}'
        )
        await store.call(Store.set_anchors, [Anchor(k, 0.0, 0.0) for k in (1, 2, 3)])
        with caplog.at_level(logging.WARNING, logger="snapd.daemon.inputs"):
            calibration, anchors, sources = await estimator_inputs(EstimatorSettings(), store, None)
    finally:
        await store.close()
    assert (calibration, anchors, sources.calibration) == (Calibration(), {}, CalibrationOrigin())
    assert "the stored calibration is not used" in caplog.text
    assert "must be negative in dbm" in caplog.text
    assert "the stored anchors are not used: sensors 1 and 2 are both at (0, 0)" in caplog.text
