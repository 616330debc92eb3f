"""Zenoh key expressions: construction, rejection of bad names, parsing."""
import pytest

from bus_schemas import (Delivery, Trace, KEY_MESSAGES, AreaState, ClockTick, ControlCommand, FaultAck, FaultCommand, Keys,
                         PMUBatch,
                         MeasurementSet, ParsedKey, PMUFrame, Status, check_name)

K = Keys("run42")


def test_concrete_keys():
    assert K.pmu("A1", "B1") == "gridmpc/run42/pmu/A1/B1"
    assert K.pdc("A2") == "gridmpc/run42/pdc/A2"
    assert K.state("A3") == "gridmpc/run42/state/A3"
    assert K.ctrl("A1") == "gridmpc/run42/ctrl/A1"
    assert K.act("A1") == "gridmpc/run42/act/A1"
    assert K.tie("A4") == "gridmpc/run42/tie/A4"
    assert K.clock() == "gridmpc/run42/clock"
    assert K.fault() == "gridmpc/run42/fault"
    assert K.fault_ack() == "gridmpc/run42/fault_ack"
    assert K.status("A1") == "gridmpc/run42/status/A1"
    assert K.alive("plant") == "gridmpc/run42/alive/plant"


def test_wildcards():
    assert K.pmu_all("A1") == "gridmpc/run42/pmu/A1/*"
    assert K.pmu_all() == "gridmpc/run42/pmu/*/*"
    assert K.pmu_tree() == "gridmpc/run42/pmu/**"
    assert K.alive_all() == "gridmpc/run42/alive/*"
    assert K.status_all() == "gridmpc/run42/status/*"
    assert [K.pdc_all(), K.state_all(), K.ctrl_all(), K.act_all(), K.tie_all()] == [
        f"gridmpc/run42/{k}/*" for k in ("pdc", "state", "ctrl", "act", "tie")]
    assert K.everything() == "gridmpc/run42/**"


def test_runs_are_separated():
    assert Keys("r1").pmu("A1", "B1") != Keys("r2").pmu("A1", "B1")
    assert Keys("r1").parse(Keys("r2").clock()) is None


BAD_NAMES = ["", "a/b", "*", "**", "A*", "$x", "a#b", "a?b", "a b", "x" * 65, "é", "a.b", "a\n", None, 5, b"A1"]


@pytest.mark.parametrize("bad", BAD_NAMES, ids=repr)
def test_bad_names_rejected(bad):
    with pytest.raises(ValueError, match=r"\[A-Za-z0-9_-\]"):
        Keys(bad)
    with pytest.raises(ValueError):
        K.pmu("A1", bad)
    with pytest.raises(ValueError):
        K.pmu(bad, "B1")
    with pytest.raises(ValueError):
        K.ctrl(bad)
    with pytest.raises(ValueError):
        K.status(bad)
    with pytest.raises(ValueError):
        K.alive(bad)
    if bad != "*":
        with pytest.raises(ValueError):
            K.pmu_all(bad)


def test_good_names_accepted():
    for ok in ("A1", "run-2024_06_13", "x" * 64, "0", "_", "-"):
        assert check_name("id", ok) == ok
        assert Keys(ok).clock() == f"gridmpc/{ok}/clock"


def test_parse_round_trip():
    cases = {
        K.pmu("A1", "G3"): ParsedKey("pmu", "A1", "G3"),
        K.pmub("A2"): ParsedKey("pmub", "A2"),
        K.pdc("A2"): ParsedKey("pdc", "A2"),
        K.state("A2"): ParsedKey("state", "A2"),
        K.dstate("A2"): ParsedKey("dstate", "A2"),
        K.trace(): ParsedKey("trace"),
        K.est("A1"): ParsedKey("est", "A1"),
        K.ctrl("A3"): ParsedKey("ctrl", "A3"),
        K.act("A3"): ParsedKey("act", "A3"),
        K.tie("A4"): ParsedKey("tie", "A4"),
        K.clock(): ParsedKey("clock"),
        K.fault(): ParsedKey("fault"),
        K.fault_ack(): ParsedKey("fault_ack"),
        K.status("wams"): ParsedKey("status", None, "wams"),
        K.alive("recorder"): ParsedKey("alive", None, "recorder"),
        K.op(): ParsedKey("op"),
    }
    for key, parsed in cases.items():
        assert K.parse(key) == parsed, key
    assert {p.kind for p in cases.values()} == set(KEY_MESSAGES)
    assert K.parse_pmu(K.pmu("A1", "B7")) == ("A1", "B7")
    assert K.parse_pdc(K.pdc("A2")) == "A2" and K.parse_state(K.state("A3")) == "A3"
    assert K.parse_ctrl(K.ctrl("A1")) == "A1" and K.parse_act(K.act("A5")) == "A5"
    assert K.parse_tie(K.tie("A4")) == "A4" and K.parse_pmub(K.pmub("A1")) == "A1"
    assert K.pmub_all() == "gridmpc/run42/pmub/*"
    assert K.parse_status(K.status("A1")) == "A1" and K.parse_alive(K.alive("plant")) == "plant"


@pytest.mark.parametrize("key", [
    "gridmpc/run42/pmu/A1", "gridmpc/run42/pmu/A1/B1/x", "gridmpc/run42/pmu/A1/*", "gridmpc/run42/pmu/**",
    "gridmpc/other/pmu/A1/B1", "gridmpc/run42/pmx/A1/B1", "gridmpc/run42", "gridmpc/run42/clock/x",
    "gridmpc/run42/pdc", "gridmpc/run42/pdc/", "gridmpc/run42/pmub", "gridmpc/run42/pmub/A1/B1", "gridmpc/run42/pdc/A 1", "xgridmpc/run42/clock",
    "/gridmpc/run42/clock", "gridmpc/run42/clock/", "", None, 42,
])
def test_parse_rejects_non_matching(key):
    assert K.parse(key) is None
    assert K.parse_pmu(key) is None and K.parse_pdc(key) is None and K.parse_status(key) is None


def test_typed_parsers_reject_other_kinds():
    assert K.parse_pmu(K.pdc("A1")) is None
    assert K.parse_pmu(K.pmub("A1")) is None and K.parse_pmub(K.pdc("A1")) is None
    assert K.parse_pdc(K.ctrl("A1")) is None
    assert K.parse_ctrl(K.act("A1")) is None
    assert K.parse_act(K.ctrl("A1")) is None
    assert K.parse_status(K.alive("A1")) is None
    assert K.parse_alive(K.status("A1")) is None


def test_key_message_types():
    assert Keys.message_type("pmu") is PMUFrame and Keys.message_type("pmub") is PMUBatch
    assert KEY_MESSAGES["pdc"] is MeasurementSet and KEY_MESSAGES["tie"] is MeasurementSet
    assert KEY_MESSAGES["state"] is AreaState
    assert KEY_MESSAGES["ctrl"] is ControlCommand and KEY_MESSAGES["act"] is Delivery
    assert KEY_MESSAGES["dstate"] is AreaState and KEY_MESSAGES["trace"] is Trace
    assert KEY_MESSAGES["clock"] is ClockTick and KEY_MESSAGES["fault"] is FaultCommand
    assert KEY_MESSAGES["fault_ack"] is FaultAck and KEY_MESSAGES["status"] is Status
    from bus_schemas import OperatorCommand, Presence

    assert KEY_MESSAGES["alive"] is Presence and KEY_MESSAGES["op"] is OperatorCommand
    with pytest.raises(KeyError):
        Keys.message_type("nope")
