"""Fault commands: the catalogue's checks, target checks against the case, grid events, schedules."""
import pytest

from gridmpc.faults import (KINDS, FaultError, Targets, check_targets, grid_events, parse, random_schedule,
                            schedule_from, to_toml_rows)


@pytest.fixture(scope="module")
def targets():
    from gridmpc.runtime.context import build_context
    from gridmpc.runtime.runconfig import RunConfig

    cfg = RunConfig()
    cfg.run.duration = 10.0
    return Targets.of(build_context(cfg.validate()))


@pytest.mark.parametrize("kind, params, msg", [
    ("frobnicate", {}, "unknown fault kind 'frobnicate'"),
    ("bus_fault", {"bus": 1}, "bus_fault needs duration"),
    ("bus_fault", {"bus": 1, "duration": -0.05}, "duration must be > 0, got -0.05"),
    ("bus_fault", {"bus": 1, "duration": 0.0}, "duration must be > 0"),
    ("bus_fault", {"bus": 0, "duration": 0.05}, "bus must be a positive integer"),
    ("bus_fault", {"bus": 1, "duration": 0.05, "colour": "red"}, "does not take colour"),
    ("bus_fault", {"bus": 1, "duration": float("nan")}, "duration must be a finite number"),
    ("line_trip", {"line": "1-1"}, "joins a bus to itself"),
    ("line_trip", {"line": "one-two"}, "two bus numbers"),
    ("pmu_bias", {"area": "A1", "pmu": "STATE", "duration": 1.0, "value": 0.1}, "does not apply to the state"),
    ("pmu_noise", {"area": "A1", "pmu": "B1", "duration": 1.0, "value": -1.0}, "value must be >= 0"),
    ("net_loss", {"area": "A1", "value": 1.5, "duration": 1.0}, "value must be <= 1"),
    ("net_latency", {"area": "A1", "value": 100.0, "duration": 1.0, "path": "up"}, "path must be"),
    ("proc_kill", {"process": "A1; rm -rf /"}, "process must be a name"),
])
def test_parse_refuses_with_a_clear_message(kind, params, msg):
    with pytest.raises(FaultError, match=msg.replace("(", r"\(").replace(")", r"\)")):
        parse(kind, params, 1.0)


def test_parse_refuses_negative_time():
    with pytest.raises(FaultError, match="t must be >= 0"):
        parse("gen_trip", {"gen": 3}, -1.0)


def test_parse_normalizes_lines_and_numbers():
    s = parse("line_trip", {"line": [27, 1], "duration": 1}, 2)
    assert s.params == {"line": "27-1", "duration": 1.0} and s.t == 2.0 and s.owner == "plant"
    assert parse("proc_hang", {"process": "A2", "duration": 0.5}).owner == "supervisor"
    assert parse("pmu_dropout", {"area": "A1", "pmu": "*", "duration": 0.5}).owner == "wams"
    assert {k.owner for k in KINDS.values()} == {"plant", "wams", "supervisor"}


@pytest.mark.parametrize("kind, params, msg", [
    ("bus_fault", {"bus": 999, "duration": 0.05}, "no bus 999 in the case"),
    ("line_trip", {"line": "1-2"}, "no line 1-2 in the case"),   # the TCSC splits 1-2 into 1-69-70-2
    ("gen_trip", {"gen": 17}, "no generator G17"),
    ("pmu_dropout", {"area": "A9", "pmu": "*", "duration": 1.0}, "no area 'A9'"),
    ("pmu_dropout", {"area": "A1", "pmu": "B2", "duration": 1.0}, "no PMU 'B2' in area A1"),
    ("proc_kill", {"process": "wams"}, "'wams' is not a controller of this run"),
])
def test_targets_are_checked_against_the_case_and_run(targets, kind, params, msg):
    with pytest.raises(FaultError, match=msg):
        check_targets(parse(kind, params, 1.0), targets)


def test_targets_accept_what_exists_and_refuse_after_the_end(targets):
    for kind, params in (("bus_fault", {"bus": 1, "duration": 0.05, "trip_line": "1-27"}),
                         ("line_trip", {"line": "27-1"}), ("gen_trip", {"gen": 16}),
                         ("pmu_nan", {"area": "A2", "pmu": "B27", "duration": 1.0}),
                         ("pmu_freeze", {"area": "A1", "pmu": "STATE", "duration": 1.0}),
                         ("proc_restart", {"process": "A2"})):
        check_targets(parse(kind, params, 1.0), targets)
    with pytest.raises(FaultError, match="after the end of the run"):
        check_targets(parse("gen_trip", {"gen": 16}, 10.5), targets)


def test_grid_events_of_each_kind():
    ev = grid_events(parse("bus_fault", {"bus": 1, "duration": 0.05}), 1.0)
    assert [(e.t, e.kind, e.get("bus")) for e in ev] == [(1.0, "fault", 1), (1.05, "clear_fault", 1)]
    ev = grid_events(parse("bus_fault", {"bus": 1, "duration": 0.05, "trip_line": "1-27", "x": 0.01}), 2.0)
    assert [e.kind for e in ev] == ["fault", "clear_fault", "trip_line"]
    assert ev[0].get("x") == 0.01 and ev[2].get("line") == (1, 27) and ev[2].t == pytest.approx(2.05)
    ev = grid_events(parse("line_trip", {"line": "1-27", "duration": 0.5}), 3.0)
    assert [(e.t, e.kind) for e in ev] == [(3.0, "trip_line"), (3.5, "reclose_line")]
    assert [e.kind for e in grid_events(parse("line_trip", {"line": "1-27"}), 3.0)] == ["trip_line"]
    ev = grid_events(parse("load_step", {"bus": 20, "dP": 1.5}), 4.0)[0]
    assert ev.kind == "load_step" and ev.get("dP") == 1.5 and ev.get("dQ") == 0.0
    with pytest.raises(FaultError, match="not a grid fault"):
        grid_events(parse("proc_kill", {"process": "A1"}), 1.0)


def test_grid_events_are_accepted_by_the_simulator(ps70):
    """Every grid fault's events are scheduled and applied at their times; one naming a bus the case
    does not have is refused when scheduled."""
    from plant.errors import ScenarioError
    from plant.scenario import Scenario
    from plant.simulator import Simulator

    sim = Simulator(ps70, Scenario(name="x"), step=0.005)
    want = []
    for spec in (parse("bus_fault", {"bus": 1, "duration": 0.05, "trip_line": "1-27"}),
                 parse("gen_trip", {"gen": 1}), parse("load_step", {"bus": 20, "dP": 1.0})):
        for e in grid_events(spec, 0.5):
            sim.add_event(e)
            want.append((e.t, e.describe()))
    with pytest.raises(ScenarioError, match="unknown bus 999"):
        sim.add_event(grid_events(parse("bus_fault", {"bus": 999, "duration": 0.05}), 0.5)[0])
    sim.run(0.6)
    got, want = sorted(sim.applied), sorted(want)
    assert [d for _, d in got] == [d for _, d in want] and len(want) == 5
    assert [t for t, _ in got] == pytest.approx([t for t, _ in want], abs=1e-9)


def test_schedule_from_scenario_rows_and_errors():
    rows = [{"at": 1.0, "kind": "proc_kill", "process": "A1"},
            {"at": 2.0, "kind": "pmu_nan", "area": "A1", "pmu": "B1", "duration": 0.5}]
    specs = schedule_from(rows)
    assert [s.fault_id for s in specs] == ["f1", "f2"] and specs[1].t == 2.0
    with pytest.raises(FaultError, match="inject 2: needs 'at'"):
        schedule_from([rows[0], {"kind": "proc_kill", "process": "A1"}])
    with pytest.raises(FaultError, match="inject 1: pmu_nan needs duration"):
        schedule_from([{"at": 1.0, "kind": "pmu_nan", "area": "A1", "pmu": "B1"}])


def test_random_schedule_is_seeded_mixed_and_round_trips_through_a_scenario(tmp_path, targets):
    from plant.scenario import load_scenario

    areas = {"A1": ["B1", "B9", "B70"], "A2": ["B2", "B8", "B27"]}
    a = random_schedule(7, 14, 0.5, 18.0, areas, ["A1", "A2"], lines=["1-27"])
    b = random_schedule(7, 14, 0.5, 18.0, areas, ["A1", "A2"], lines=["1-27"])
    assert [(s.kind, s.t, s.params) for s in a] == [(s.kind, s.t, s.params) for s in b]
    assert len({s.kind for s in a}) >= 12 and {s.owner for s in a} == {"plant", "wams", "supervisor"}
    assert [s.t for s in a] == sorted(s.t for s in a) and all(0.5 <= s.t < 18.0 for s in a)
    for s in a:
        check_targets(s, Targets(**{**targets.__dict__, "duration": 20.0}))
    path = tmp_path / "chaos.toml"
    path.write_text('name = "chaos"\nduration = 20.0\n' + to_toml_rows(a))
    again = schedule_from(load_scenario(path).inject)
    assert [(s.kind, s.t, s.params) for s in again] == [(s.kind, s.t, s.params) for s in a]
