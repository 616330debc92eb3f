"""Every field of [run], [wams] and [mpc]: a value at each end of its range is taken, values beyond
it (and of the wrong type) are refused with a message naming the field. The table must name every
field: a field added without its range fails here."""
from dataclasses import fields

import pytest

from area_controller.schemes import MPCSettings
from gridmpc.runtime.runconfig import RunConfig, RunSection, WamsSection
from plant.errors import GridMPCError, SettingsError

NAN, INF = float("nan"), float("inf")

# field: (good values, bad values)
RUN = {
    "id": (["r1", "a" * 64], ["", "a b", "a" * 65, 5]),
    "case": (["paper70", "x.toml"], ["", 3, None]),
    "scenario": (["fault-bus1"], ["", 1.0]),
    "scheme": (["none", "central", "implicit", "coord1", "coord2"], ["magic", ""]),
    "areas": (["paper70-2areas"], ["", None]),
    "estimator": (["boundary", "coi"], ["kalman"]),
    "duration": ([0.01, 20, 999_999.0], [0, -5, NAN, INF, 1e6, True, "20"]),
    "step": ([1e-5, 0.005, 0.05], [0, 1e-6, 0.051, -0.005, NAN, "0.005"]),
    "control_period": ([0.1, 0.05, 10.0], [0, -0.1, 10.005, NAN, 0.0123]),
    "clock": (["lockstep", "realtime"], ["fast"]),
    "speed": ([0.001, 1, 1e6], [0, -1, NAN, INF, True]),
    "seed": ([0, 1, 2**32 - 1], [-1, 2**32, 1.5, True, "1"]),
    "out": (["out/x"], ["", 0]),
    "timeout_s": ([0.01, 3600], [0, -1, 3601, NAN]),
    "startup_s": ([0.01, 3600], [0, 3601, INF]),
    "hold_s": ([0, 3600], [-0.1, 3601, NAN, True]),
    "ramp_s": ([0, 0.5], [-1, INF]),
    "silent_speed": ([0, 5], [-1, NAN, True]),
    "supervised": ([True, False], [1, "true"]),
    "stale_margin_s": ([0, 0.1], [-0.1, NAN]),
    "update_models": ([True, False], [0, "yes"]),
    "after_gen_trip": (["stop", "keep"], ["go"]),
    "max_speed": ([0, 4], [-2, NAN, "4"]),
    "guard": ([True, False], [1, "on"]),
    "guard_rate_limit": ([0.01, 1.5, 1e6], [0, -1, NAN, True]),
    "guard_growth": ([1.01, 2.0], [1.0, 0.5, INF]),
    "guard_quiet_s": ([0, 10, 3600], [-1, 3601, NAN]),
    "state": (["pmu", "ideal"], ["exact", 1]),
    "pmu_noise": ([0, 0.002, 0.5], [-0.01, 0.51, NAN, True]),
}
WAMS = {
    "latency_ms": ([0, 50, 60_000], [-1, 60_001, NAN, "5"]),
    "jitter_ms": ([0, 10], [-1, INF]),
    "loss": ([0, 0.5, 0.999], [-0.1, 1.0, 1.5, NAN]),
    "cmd_latency_ms": ([None, 0, 20], [-1, NAN]),
    "cmd_jitter_ms": ([None, 0, 5], [-5, "x"]),
    "cmd_loss": ([None, 0, 0.9], [1.0, -0.5]),
    "reorder": ([True, False], [1, "no"]),
    # IEEE C37.118.1 on a 60 Hz system (10 to 60), a reporting instant on every control instant
    "pmu_rate": ([10, 50, 60], [0, 5, 25, 61, 200, NAN]),
    "pdc_wait_ms": ([None, 0, 100], [-1, NAN]),
    "source": (["bus", "c37118"], ["zmq", 1]),
    "c37118_source": ([[], ["127.0.0.1:4712", "udp:127.0.0.1:4713/7"]], [["nohost"], ["127.0.0.1:4712/0"]]),
    "c37118_serve": (["", "127.0.0.1:4712"], ["127.0.0.1:port"]),
    "c37118_udp": ([True, False], [1, "yes"]),
    "c37118_idcode": ([1, 65534], [0, 65535, True]),
    "c37118_idcodes": ([{}, {"B1": 7}], [{"B1": 0}, {"B1": 3, "B2": 3}, []]),
    "c37118_epoch": ([0, 2**32 - 1], [-1, 2**32, 1.5]),
    "c37118_format": (["float-polar", "int-rect"], ["hex"]),
    "c37118_base_kv": ([345.0, 0.1], [0, -1, NAN]),
}
MPC = {
    "dt": ([0.001, 0.1, 10], [0, 0.0005, 11, NAN]),
    "Hp": ([3, 500], [0, 501, 2.5, True]),
    "Hu": ([1, 3], [0, 16, 1.0]),
    "u_max": ([1e-4, 0.1, 10], [0, -0.1, 11, NAN]),
    "q_speed": ([1e-6, 1, 1e12], [0, -5, NAN, INF, "1"]),
    "r_tie": ([0, 3e-6], [-1e-6, NAN]),
    "r_input": ([0, 1e-3], [-1, INF, True]),
    "feedback": (["innovation", "paper"], ["kalman"]),
    "offset_decay": ([0, 0.6, 1], [-0.1, 1.1, NAN]),
    "demean": ([True, False], [1, "false"]),
    "discretization": (["zoh", "euler"], ["tustin"]),
    "euler_delta": ([0.001, 0.1], [0, -0.001, 0.2]),
    "deadline": ([None, 0.05], [0, -1, NAN]),
    "delay": ([0, 0.1, 3600], [-0.01, 3601, NAN]),
}


def test_every_field_has_a_range():
    assert set(RUN) == {f.name for f in fields(RunSection)}
    assert set(WAMS) == {f.name for f in fields(WamsSection)}
    assert set(MPC) == {f.name for f in fields(MPCSettings)}


# values that are only in range together with another field: (section, field, value) -> other fields
WITH = {
    ("run", "step", 0.05): {"run.control_period": 0.1, "wams.pmu_rate": 20.0},
    ("run", "control_period", 0.05): {"wams.pmu_rate": 60.0},
    ("run", "control_period", 10.0): {"wams.pmu_rate": 10.0},
    ("wams", "pmu_rate", 10): {"run.control_period": 0.1},
    ("mpc", "dt", 0.001): {"mpc.euler_delta": 0.001},
    ("wams", "source", "c37118"): {"wams.c37118_source": ["127.0.0.1:4712"], "run.clock": "realtime"},
}


def _cfg(section: str, name: str, value) -> RunConfig:
    c = RunConfig()
    extra = WITH.get((section, name, value), {}) if isinstance(value, (str, int, float)) else {}
    for key, v in {f"{section}.{name}": value, **extra}.items():
        sec, field = key.split(".")
        if sec == "mpc":
            c.mpc[field] = v
        else:
            setattr(getattr(c, sec), field, v)
    return c


def _check(c: RunConfig, section: str):
    if section == "mpc" and "dt" in c.mpc:     # [mpc] dt comes from [run] control_period: checked on its own
        return MPCSettings(**c.mpc).validate()
    return c.validate()


def _cases(which):
    return [pytest.param(sec, n, v, id=f"{sec}.{n}={v!r}") for sec, table in (("run", RUN), ("wams", WAMS), ("mpc", MPC))
            for n, vals in table.items() for v in vals[which]]


@pytest.mark.parametrize("section, name, value", _cases(0))
def test_value_in_range_is_taken(section, name, value):
    _check(_cfg(section, name, value), section)


@pytest.mark.parametrize("section, name, value", _cases(1))
def test_value_out_of_range_is_refused_naming_the_field(section, name, value):
    with pytest.raises(GridMPCError) as exc:
        _check(_cfg(section, name, value), section)
    msg = str(exc.value)
    named = {"Hu": "horizons", "Hp": "horizons", "id": "run id", "c37118_serve": "c37118_source / c37118_serve"}.get(name, name)
    assert name in msg or named in msg, msg


def test_unknown_mpc_key_is_refused():
    c = RunConfig()
    c.mpc["q_sped"] = 1.0
    with pytest.raises(SettingsError, match=r"\[mpc\]"):
        c.validate()
