"""The run configuration: the file round trip and environment overrides (every field's range:
test_settings_ranges.py)."""
import pytest

from gridmpc.runtime.runconfig import RunConfig, load_run_config
from plant.errors import SettingsError


def cfg_with(**run):
    c = RunConfig()
    for k, v in run.items():
        setattr(c.run, k, v)
    return c


def test_silent_speed_round_trip_and_environment(tmp_path):
    c = cfg_with(silent_speed=0.0).validate()        # 0: no pacing, allowed
    p = tmp_path / "run.toml"
    c.write(p)
    assert load_run_config(p, env={}).run.silent_speed == 0.0
    assert load_run_config(p, env={"GRIDMPC_RUN_SILENT_SPEED": "7.5"}).run.silent_speed == 7.5
    assert RunConfig().run.silent_speed == 5.0


@pytest.mark.parametrize("wams, match", [
    ({"source": "pmu"}, "wams source must be 'bus' or 'c37118'"),
    ({"source": "c37118"}, "needs c37118_source"),
    ({"source": "c37118", "c37118_source": ["127.0.0.1:4712"]}, "needs the realtime clock"),
    ({"c37118_serve": "localhost"}, "HOST:PORT"),
    ({"c37118_serve": "127.0.0.1:4712", "pmu_rate": 12.5}, "whole number of frames per second"),
    ({"c37118_format": "int16"}, "c37118_format must be one of"),
    ({"c37118_idcode": 0}, "c37118_idcode must be an integer in 1..65534"),
    ({"c37118_idcodes": {"B1": 5, "B2": 5}}, "must be distinct"),
    ({"c37118_epoch": -1}, "c37118_epoch must be a UNIX second"),
])
def test_bad_c37118_settings_are_refused(wams, match):
    c = RunConfig()
    for k, v in wams.items():
        setattr(c.wams, k, v)
    with pytest.raises(SettingsError, match=match):
        c.validate()


def test_c37118_settings_round_trip_and_environment(tmp_path):
    c = cfg_with(clock="realtime")
    c.wams.source, c.wams.c37118_source = "c37118", ["127.0.0.1:4712", "udp:127.0.0.1:4713/7"]
    c.wams.c37118_serve, c.wams.c37118_idcodes, c.wams.c37118_epoch = "127.0.0.1:4712", {"B1": 1001, "G3": 9}, 1_700_000_000
    c.validate()
    p = tmp_path / "run.toml"
    c.write(p)
    back = load_run_config(p, env={})
    assert back.wams == c.wams
    env = load_run_config(p, env={"GRIDMPC_WAMS_C37118_SOURCE": "127.0.0.1:1,127.0.0.1:2"})
    assert env.wams.c37118_source == ["127.0.0.1:1", "127.0.0.1:2"]
