"""The run configuration: every field checked, the file round trip and environment overrides."""
import pytest

from gridmpc.runconfig import RunConfig, load_run_config
from plant.errors import SettingsError


def cfg_with(**run):
    c = RunConfig()
    for k, v in run.items():
        setattr(c.run, k, v)
    return c


@pytest.mark.parametrize("field, value, match", [
    ("silent_speed", -1.0, "silent_speed must be a number >= 0"),
    ("silent_speed", float("nan"), "silent_speed must be a number >= 0"),
    ("silent_speed", True, "silent_speed must be a number >= 0"),
    ("max_speed", -2.0, "max_speed must be a number >= 0"),
    ("hold_s", -0.1, r"hold_s must be a number of seconds in \[0, 3600\]"),
    ("timeout_s", 0.0, "timeout_s must be a positive number"),
    ("clock", "fast", "clock must be 'lockstep' or 'realtime'"),
    ("scheme", "magic", "unknown scheme"),
    ("control_period", 0.0123, "control_period must be a multiple of the plant step"),
])
def test_bad_run_settings_are_refused(field, value, match):
    with pytest.raises(SettingsError, match=match):
        cfg_with(**{field: value}).validate()


def test_silent_speed_round_trip_and_environment(tmp_path):
    c = cfg_with(silent_speed=0.0).validate()        # 0: no pacing, allowed
    p = tmp_path / "run.toml"
    c.write(p)
    assert load_run_config(p, env={}).run.silent_speed == 0.0
    assert load_run_config(p, env={"GRIDMPC_RUN_SILENT_SPEED": "7.5"}).run.silent_speed == 7.5
    assert RunConfig().run.silent_speed == 5.0
