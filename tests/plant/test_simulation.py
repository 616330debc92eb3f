"""Nonlinear simulation: steady state, PST's own fault run sample for sample, events, inputs."""
import numpy as np
import pytest

from plant.errors import ScenarioError, SettingsError
from plant.scenario import SCENARIOS_DIR, Scenario, load_scenario, make_event, pst_time_grid
from plant.simulator import Simulator
from tests.conftest import read_table


@pytest.mark.parametrize("pst", [False, True], ids=["uniform-5ms", "pst-steps"])
def test_flat_run_stays_put(ps16, pst):
    sim = Simulator(ps16, load_scenario("flat"), pst_steps=pst)
    rec = sim.run(20.0)
    assert rec.t[-1] == pytest.approx(20.0)
    assert np.max(np.abs(rec.omega() - 1.0)) < 1e-7
    assert np.max(np.abs(rec.x - ps16.x0)) < 1e-6


def test_pst_step_grid_uses_floor_rounding():
    rows = [(0.0, 0.01), (0.10, 0.005), (0.15, 0.005), (0.20, 0.005), (0.50, 0.01), (1.0, 0.02)]
    grid = pst_time_grid(rows, 5.0)
    assert [n for _, _, n in grid] == [10, 9, 10, 60, 50, 200]   # 9 fault-on steps, not 10 (PST)
    assert sum(n for _, _, n in grid) == 339


def test_matches_pst_fault_run(ps16):
    """PST's trip of line 1-2 after a bus-1 fault, compared sample by sample over 0-10 s."""
    ref = read_table("pst_fault_bus1_trip.csv")
    sim = Simulator(ps16, load_scenario("pst-fault-bus1-trip"), pst_steps=True)
    rec = sim.run(10.0)
    assert rec.n == ref["t"].size
    np.testing.assert_allclose(rec.t, ref["t"], atol=1e-9)
    om = rec.omega()
    err = np.array([np.max(np.abs(om[:, g] - ref[f"omega_G{g + 1}"])) for g in range(16)])
    assert err.max() < 2e-4            # the acceptance bound
    assert err.max() < 1e-8            # what we actually achieve (the reference is printed to 10 digits)
    p98 = rec.line("9-8").real
    r98 = ref["P_9_8"]
    rms = np.sqrt(np.mean((p98 - r98) ** 2))
    assert rms < 0.05 * np.sqrt(np.mean((r98 - r98[0]) ** 2))
    assert rms < 1e-7
    np.testing.assert_allclose(rec.line("1-2").real, ref["P_1_2"], atol=1e-6)   # 0 once the line is out
    np.testing.assert_allclose(np.abs(rec.V[:, 0]), ref["V_1"], atol=1e-6)


def test_uniform_step_close_to_pst_schedule(data16m):
    """Same equations, two step schedules: the integration error is small (PST notes ~2e-4 pu)."""
    from plant.system import PowerSystem

    ps = PowerSystem(data16m, pst_compat=False)
    a = Simulator(ps, load_scenario("fault-bus1"), pst_steps=True).run(5.0)
    b = Simulator(ps, load_scenario("fault-bus1"), step=0.005).run(5.0)
    wa = np.array([np.interp(b.t, a.t, a.omega()[:, g]) for g in range(16)]).T
    assert np.max(np.abs(wa - b.omega())) < 3e-4   # PST notes ~2e-4 for this comparison
    assert np.max(np.abs(b.omega() - 1)) > 1e-3    # and the fault is a real disturbance


def _run(ps, events, T=3.0):
    sc = Scenario(name="t", events=[make_event(e) for e in events], duration=T)
    return Simulator(ps, sc, step=0.01).run(T)


def test_generator_trip_freezes_unit_and_system_decelerates(ps16):
    rec = _run(ps16, [{"t": 0.5, "kind": "trip_gen", "gen": 5}])
    w = rec.omega()
    k = rec.t > 0.6
    assert np.ptp(w[k, 4]) == 0.0                # tripped unit frozen
    others = np.delete(w, 4, axis=1)
    assert np.all(others[-1] < 1.0 - 1e-4)       # 505 MW lost, no governors: speeds fall
    assert np.allclose(rec.pe[k, 4], 0.0)


def test_load_step_and_line_reclose(ps16):
    rec = _run(ps16, [{"t": 0.2, "kind": "load_step", "bus": 20, "dP": 2.0, "dQ": 0.0}])
    assert np.all(rec.omega()[-1] < 1.0)         # more load, frequency falls
    rec2 = _run(ps16, [{"t": 0.2, "kind": "trip_line", "line": [8, 9]},
                       {"t": 0.4, "kind": "reclose_line", "line": [8, 9]}], T=0.6)
    p98 = rec2.line("9-8").real
    assert abs(p98[np.argmin(np.abs(rec2.t - 0.3))]) == 0.0      # out
    assert abs(p98[-1]) > 0.05                                    # back in


def test_exciter_input_raises_terminal_voltage(ps16):
    sim = Simulator(ps16, None, step=0.01)
    sim.advance(0.5)
    sim.set_inputs({"exc_G1": 0.02})
    sim.advance(2.0)
    sim.finish()
    vt = np.abs(sim.rec.V[:, ps16.bus_idx[53]])
    assert vt[-1] > vt[0] + 1e-3
    with pytest.raises(SettingsError):
        sim.set_inputs(np.full(ps16.n_inputs, np.nan))
    with pytest.raises(KeyError):
        sim.set_inputs({"exc_G12": 0.1})         # G12 has no exciter in data16m


def test_bad_scenarios_rejected(ps16, tmp_path):
    with pytest.raises(ScenarioError, match="unknown bus 99"):
        Simulator(ps16, Scenario("x", [make_event({"t": 0.1, "kind": "fault", "bus": 99})]))
    with pytest.raises(ScenarioError, match="no line 1-5"):
        Simulator(ps16, Scenario("x", [make_event({"t": 0.1, "kind": "trip_line", "line": [1, 5]})]))
    with pytest.raises(ScenarioError, match="unknown event kind"):
        make_event({"t": 0.1, "kind": "meteor", "bus": 1})
    with pytest.raises(ScenarioError, match="t must be a finite number >= 0"):
        make_event({"t": -1, "kind": "fault", "bus": 1})
    p = tmp_path / "s.toml"
    p.write_text('name="s"\nduration=-2\n')
    with pytest.raises(ScenarioError, match="duration"):
        load_scenario(p)
    with pytest.raises(SettingsError):
        Simulator(ps16, None, step=0.5)


def test_a_run_does_not_depend_on_what_ran_before_on_the_same_system(ps70):
    """The network solver keeps a chord Jacobian and prediction errors per network; a new run
    resets them, so a run is reproducible bit for bit whatever was simulated before."""
    from plant.scenario import load_scenario
    from plant.simulator import Simulator

    sc = load_scenario("fault-bus1")
    a = Simulator(ps70, sc, step=0.005).run(1.0)
    other = Simulator(ps70, load_scenario("fault-bus29"), step=0.01)
    other.set_inputs({"tcsc_1": 0.1})
    other.run(2.0)
    b = Simulator(ps70, sc, step=0.005).run(1.0)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.lines, b.lines)


def test_bus_voltages_read_during_a_run_are_those_of_the_whole_run(ps70):
    """The recorder expands bus voltages from the network solutions on read: reading them part way
    (as the plant process does for its recorder rows) and again at the end gives the samples of one
    read at the end, across the fault's three networks; and V at bus 1 is 0 during the fault."""
    sc = load_scenario("fault-bus1")
    a = Simulator(ps70, sc)
    parts = []
    for t in (0.12, 0.5, 2.0):
        a.advance(t)
        parts.append(a.rec.V.copy())
    b = Simulator(ps70, sc)
    b.advance(2.0)
    Vb = b.rec.V
    assert a.rec.n == b.rec.n == parts[-1].shape[0]
    for p in parts:
        np.testing.assert_allclose(p, Vb[: p.shape[0]], rtol=0, atol=1e-12)   # BLAS blocks differ
    t = b.rec.t
    on = (t > 0.1 + 1e-9) & (t < 0.15 - 1e-9)
    assert on.sum() >= 8 and np.max(np.abs(Vb[on, ps70.bus_idx[1]])) < 1e-5
    assert np.min(np.abs(Vb[t < 0.1 - 1e-9, ps70.bus_idx[1]])) > 0.9


def test_a_scenario_extends_another(tmp_path):
    """extends: the base's events and injections first, its duration and step schedule unless set
    here; a cycle or a bad base is refused."""
    base = load_scenario("fault-bus1")
    p = tmp_path / "more.toml"
    p.write_text('extends = "fault-bus1"\nname = "more"\nduration = 8\n'
                 '[[events]]\nt = 2.0\nkind = "trip_line"\nline = [8, 9]\n'
                 '[[inject]]\nat = 3.0\nkind = "pmu_dropout"\narea = "A1"\npmu = "B1"\nduration = 1.0\n')
    sc = load_scenario(p)
    assert sc.name == "more" and sc.duration == 8.0 and sc.pst_steps == base.pst_steps
    assert sc.events[:2] == base.events and sc.events[2].kind == "trip_line" and len(sc.inject) == 1
    c = tmp_path / "c.toml"
    c.write_text(f'extends = "{c}"\n')
    with pytest.raises(ScenarioError, match="'extends' forms a cycle"):
        load_scenario(c)
    c.write_text('extends = "no-such-scenario"\n')
    with pytest.raises(ScenarioError, match="scenario 'no-such-scenario' not found"):
        load_scenario(c)
    c.write_text('extends = 3\n')
    with pytest.raises(ScenarioError, match="extends must be a scenario name"):
        load_scenario(c)


@pytest.mark.parametrize("name", sorted(p.stem for p in SCENARIOS_DIR.glob("*.toml")))
def test_every_shipped_scenario_runs_on_its_case(ps70, name):
    """Every scenario in scenarios/ loads, names only what its case has (npcc48 for the
    ``npcc48-*`` scenarios, paper70 for the others), and runs its first 0.3 s."""
    sc = load_scenario(name)
    assert sc.name == name and sc.duration > 0
    if name.startswith("npcc48"):
        from plant.case import load_case
        from plant.system import PowerSystem
        sim = Simulator(PowerSystem(load_case("npcc48")), sc)
    else:
        sim = Simulator(ps70, sc)
    sim.advance(0.3)
    assert np.all(np.isfinite(sim.x))
