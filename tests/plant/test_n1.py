"""How a contingency ends: PST's low-voltage load switch and the continuous characteristic, islands
(their frequencies against closed forms), units left without load, loss of synchronism, and the
message of every early stop."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from plant.case import load_case
from plant.errors import NetworkSolutionError, RunStopped, SettingsError
from plant.models.load import low_voltage_admittance, nc_current
from plant.scenario import Scenario, corridors, line_fault_scenario, make_event
from plant.simulator import Simulator
from plant.system import PowerSystem

TWO_ISLANDS = Path(__file__).resolve().parents[1] / "data" / "two_islands.toml"


def _scenario(events, duration):
    return Scenario(name="t", events=[make_event(e) for e in events], duration=duration)


@pytest.fixture(scope="module")
def ps16c():
    return PowerSystem(load_case("data16m"), lv_load="continuous")


def test_low_voltage_rules_at_the_switch():
    """At 0.5 pu the continuous rule's admittance draws what the normal characteristic draws; PST's
    (the pre-fault impedance) draws about half of a constant-current load's current."""
    SP = np.array([0.3 + 0.1j, 0.0])
    SI = np.array([1.0 + 0.2j, 2.0])
    V0 = np.array([1.02, 0.98])
    V = 0.5 * np.exp(1j * np.array([0.3, -1.1]))
    above = nc_current(V, SP, SI, SI, np.zeros(2, bool))        # the normal characteristic at 0.5 pu
    cont = nc_current(V, SP, SI, low_voltage_admittance(SP, SI, V0, "continuous"), np.ones(2, bool))
    pst = nc_current(V, SP, SI, low_voltage_admittance(SP, SI, V0, "pst"), np.ones(2, bool))
    np.testing.assert_allclose(cont, above, rtol=1e-14)
    assert abs(pst[1]) == pytest.approx(abs(above[1]) * 0.5 / V0[1], rel=1e-12)   # the jump PST makes
    with pytest.raises(ValueError, match="rule"):
        low_voltage_admittance(SP, SI, V0, "smooth")


def test_load_model_defaults_and_options(ps16, ps70):
    assert ps16.lv_load == "pst" and ps70.lv_load == "continuous"
    with pytest.raises(Exception, match="lv_load"):
        PowerSystem(load_case("data16m"), lv_load="smooth")
    with pytest.raises(SettingsError, match="out_of_step"):
        Simulator(ps16, out_of_step="ignore")
    with pytest.raises(SettingsError, match="overspeed"):
        Simulator(ps16, overspeed_trip=0.9)


def test_corridors_of_the_68_bus_system():
    c16, c70 = corridors(load_case("data16m")), corridors(load_case("paper70"))
    assert len(c16) == 83 and c70 == c16          # the TCSC segments of paper70 count as 1-2
    assert (9, 30) in c16 and (47, 48) in c16      # parallel circuits once


def test_pst_load_switch_stop_is_reported_as_what_it_is(ps16, ps16c):
    """Fault at bus 15 on 15-16 (PST's standard disturbance): PST's switch to the pre-fault impedance
    at 0.5 pu makes bus 21's load flip between the two models and the network solution fail, as in
    PST's own run; with the continuous characteristic the same contingency runs on."""
    sim = Simulator(ps16, line_fault_scenario(ps16.network, 15, 16), pst_steps=True)
    with pytest.raises(RunStopped) as ei:
        sim.run(1.0)
    e = ei.value
    assert e.kind == "pst_load_switch" and e.info["bus"] == 21 and e.t == pytest.approx(0.1 + 1 / 60)
    assert str(e).startswith("bus 21: non-conforming load switches model at 0.5 pu and the network solution "
                             "does not converge; PST stops here too (t = 0.1167 s, after fault(bus=15) at t=0.1 s)")
    assert sim.stopped is e and sim.reports[-1]["kind"] == "pst_load_switch"
    assert sim.rec.t[-1] == pytest.approx(e.t)   # samples up to the failed step
    sim = Simulator(ps16c, line_fault_scenario(ps16c.network, 15, 16), pst_steps=True)
    sim.run(1.0)
    assert sim.stopped is None and sim.t == pytest.approx(1.0)


def test_other_network_failures_say_what_was_being_done(ps16c, monkeypatch):
    """A failed network solution names the worst bus; the run's stop adds the time and the event."""
    net = ps16c.network.reduced(ps16c.topology0)
    from plant.models.machine import internal_voltage

    psi = internal_voltage(ps16c.mac, ps16c.view(ps16c.x0, "mac"))[4]
    net.reset_solver()
    with pytest.raises(NetworkSolutionError) as ei:
        net.solve(psi, np.zeros(0), 0.05 * ps16c.Vn0, tol=1e-13, max_iter=1)
    assert ei.value.bus in set(ps16c.bus_numbers.tolist()) and "worst bus" in str(ei.value)
    net.reset_solver()
    from plant import network as nw

    real = nw.ReducedNetwork.solve

    def failing(self, *a, **k):
        if self.islands and self is not net and any(self.Y22.shape):   # any network but the intact one
            raise NetworkSolutionError("network solution did not converge in 40 iterations; worst bus 7", bus=7)
        return real(self, *a, **k)

    monkeypatch.setattr(nw.ReducedNetwork, "solve", failing)
    sim = Simulator(ps16c, _scenario([{"t": 0.1, "kind": "fault", "bus": 1}], 1.0), step=0.01, jit=False)
    with pytest.raises(RunStopped) as ei:
        sim.run()
    assert ei.value.kind == "network" and ei.value.info["bus"] == 7
    assert "worst bus 7 (t = 0.1000 s, after fault(bus=1) at t=0.1 s)" in str(ei.value)


def test_islanding_trip_of_a_step_up_transformer(ps16c):
    """Tripping 2-53 (G1's step-up transformer) leaves G1 alone on bus 53 without load: reported;
    with no load and no governor it accelerates as the swing equation says,
    omega = 1 + P_m0 / (2H) (t - t_trip); the rest of the grid runs on as one island. An overspeed
    trip takes it out, and bus 53 is de-energised."""
    sc = _scenario([{"t": 0.1, "kind": "trip_line", "line": [2, 53]}], 1.0)
    sim = Simulator(ps16c, sc, step=0.01)
    rec = sim.run()
    kinds = [r["kind"] for r in sim.reports]
    assert kinds == ["island", "island", "unit_without_load"]
    g1 = next(r for r in sim.reports if r["kind"] == "unit_without_load")
    assert g1["machines"] == ["G1"] and g1["buses"] == [53] and g1["t"] == pytest.approx(0.1)
    isl = sim.islands()
    assert isl[0]["to_t"] == pytest.approx(0.1) and len(isl[0]["machines"]) == 16
    assert [(len(i["buses"]), len(i["machines"]), i["from_t"]) for i in isl[1:]] == [(67, 15, 0.1), (1, 1, 0.1)]
    H, pm0 = ps16c.mac.H[0], ps16c.pm0[0]
    t = rec.t[rec.t > 0.1]
    w = rec.omega()[rec.t > 0.1, 0]
    # PST-compatible data16m keeps the open line's charging (X = 1e7): a residual 1e-7 coupling
    np.testing.assert_allclose(w, 1 + pm0 / (2 * H) * (t - 0.1), atol=2e-6)
    sim = Simulator(ps16c, sc, step=0.01, overspeed_trip=1.004)
    sim.run()
    trip = next(r for r in sim.reports if r["kind"] == "overspeed_trip")
    assert trip["machines"] == ["G1"] and trip["t"] == pytest.approx(0.1 + 0.004 * 2 * H / pm0, abs=0.011)
    assert sim.reports[-1]["kind"] == "de-energised" and sim.reports[-1]["buses"] == [53]
    assert sim.t == pytest.approx(1.0)


def test_island_frequencies_follow_inertia_and_droop():
    """tests/data/two_islands.toml: tripping the tie leaves G1 (H = 5 s, tg governor K = 20) with a
    1.5 pu constant-power load it fed 1.1 pu of, and G2 (H = 4 s, no governor) with a 0.6 pu load
    it fed 1.0 pu of. G2's speed ramps at 0.4/(2H); G1's follows the linear governor-swing ODE
    (solved here by matrix exponential) and settles at the droop value 1 - 0.4/K = 0.98."""
    ps = PowerSystem(load_case(str(TWO_ISLANDS)))
    assert ps.pm0 == pytest.approx([1.1, 1.0], abs=1e-8)
    sc = _scenario([{"t": 0.1, "kind": "trip_line", "line": [3, 4]}], 25.0)
    sim = Simulator(ps, sc, step=0.005, monitor=["3-4"])
    rec = sim.run()
    assert [r["kind"] for r in sim.reports] == ["island", "island"]
    t = rec.t[rec.t > 0.1] - 0.1
    w = rec.omega()[rec.t > 0.1]
    np.testing.assert_allclose(w[:, 1], 1 + 0.4 / 8.0 * t, atol=1e-9)
    g = ps.gov
    K, Ts, Tc, T5, a3, a4, H, PL, pm0 = g.K[0], g.Ts[0], g.Tc[0], g.T5[0], g.a3[0], g.a4[0], 5.0, 1.5, 1.1
    # z = [omega - 1, x1, x2, x3]: 2H w' = P_m - P_L, Ts x1' = pm0 - K w - x1, ...
    A = np.array([[0, a4 * a3 / (2 * H), a4 / (2 * H), 1 / (2 * H)],
                  [-K / Ts, -1 / Ts, 0, 0],
                  [0, (1 - a3) / Tc, -1 / Tc, 0],
                  [0, (1 - a4) * a3 / T5, (1 - a4) / T5, -1 / T5]])
    b = np.array([-PL / (2 * H), pm0 / Ts, 0, 0])
    z0 = np.array([0.0, pm0, (1 - a3) * pm0, (1 - a4) * pm0])
    zs = -np.linalg.solve(A, b)
    assert zs[0] == pytest.approx(-0.4 / K, abs=1e-12)     # the droop's steady state
    for tk in (0.5, 2.0, 6.0, 15.0, 24.9):
        k = int(np.argmin(np.abs(t - tk)))
        zk = zs + expm(A * t[k]) @ (z0 - zs)
        assert w[k, 0] - 1 == pytest.approx(zk[0], abs=2e-6)
    assert w[-1, 0] == pytest.approx(0.98, abs=2e-3)


def test_loss_of_synchronism_is_an_event(ps70):
    """A 0.3 s fault at bus 29 (beside G9's step-up) makes G9 slip a pole: the run stops when its
    rotor angle is 180 degrees from the centre of inertia, naming it; a 0.05 s fault does not;
    with the out-of-step trip G9 is taken out and the rest runs on."""
    long = [{"t": 0.1, "kind": "fault", "bus": 29}, {"t": 0.4, "kind": "clear_fault", "bus": 29}]
    sim = Simulator(ps70, _scenario(long, 2.0), step=0.01)
    with pytest.raises(RunStopped) as ei:
        sim.run()
    e = ei.value
    assert e.kind == "loss_of_synchronism" and e.info["machines"] == ["G9"] and 0.4 < e.t < 1.0
    assert str(e).startswith(f"loss of synchronism at t = {e.t:.3f} s: G9 (rotor angle more than 180 degrees "
                             "from the island's centre of inertia: G9 +")
    assert sim.reports[-1]["kind"] == "loss_of_synchronism"
    short = [{"t": 0.1, "kind": "fault", "bus": 29}, {"t": 0.15, "kind": "clear_fault", "bus": 29}]
    sim = Simulator(ps70, _scenario(short, 2.0), step=0.01)
    sim.run()
    assert sim.reports == []
    sim = Simulator(ps70, _scenario(long, 2.0), step=0.01, out_of_step="trip")
    sim.run()
    assert [r["kind"] for r in sim.reports] == ["loss_of_synchronism", "out_of_step_trip"]
    assert sim.topo.gens_out == frozenset({ps70.gen_idx[9]}) and sim.t == pytest.approx(2.0)


def test_simulate_command_writes_the_run_up_to_its_stop(tmp_path, capsys):
    """gridmpc simulate: a PST load-switch stop writes the results up to the stop, says why in the
    summary and on stderr, and exits 8 (the model's end); the islands are listed. (A loss of
    synchronism, a physical end, exits 7: tests/runtime/test_run_stops.py.)"""
    import json

    from gridmpc.cli import main

    sc = tmp_path / "n1.toml"
    sc.write_text('name = "n1-2-53"\nduration = 1.0\n'
                  'pst_steps = [[0.0, 0.01], [0.10, 0.005], [0.15, 0.005], [0.20, 0.005], [0.50, 0.01]]\n'
                  '[[events]]\nt = 0.10\nkind = "fault"\nbus = 2\n'
                  '[[events]]\nt = 0.15\nkind = "open_line_end"\nline = [2, 53]\nbus = 2\n'
                  '[[events]]\nt = 0.20\nkind = "trip_line"\nline = [2, 53]\n')
    rc = main(["simulate", "--case", "data16m", "--scenario", str(sc), "--pst-steps", "--out", str(tmp_path / "a"),
               "--no-plot"])
    err = capsys.readouterr().err
    s = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert rc == 8 and "stopped at t = 0.100 of 1 s: bus 26: non-conforming load switches model at 0.5 pu" in err
    assert err.rstrip().endswith("(exit code 8)")
    assert s["stopped"]["kind"] == "pst_load_switch" and s["stopped"]["bus"] == 26 and s["settings"]["lv_load"] == "pst"
    rc = main(["simulate", "--case", "data16m", "--scenario", str(sc), "--pst-steps", "--lv-load", "continuous",
               "--overspeed-trip", "1.01", "--out", str(tmp_path / "b"), "--no-plot"])
    out = capsys.readouterr().out
    s = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert rc == 0 and s["stopped"] is None and "G1 left without load (island of bus 53)" in out
    assert [i["machines"] for i in s["islands"]][1:] == [[f"G{g}" for g in range(2, 17)], ["G1"]]
    assert s["islands"][2]["to_t"] == pytest.approx(s["reports"][-2]["t"])     # ended by the trip
    assert [r["kind"] for r in s["reports"]][-2:] == ["overspeed_trip", "de-energised"]
    assert main(["simulate", "--case", "data16m", "--scenario", str(sc), "--overspeed-trip", "0.9",
                 "--out", str(tmp_path / "c")]) == 2


def _with_g9_pss(row):
    """paper70 with G9's PSS row (K, Tw, T1, T2, T3, T4, Vmax, Vmin) replaced."""
    c = load_case("paper70")
    t = c.tables["pss"]
    t[[i for i in range(len(t)) if int(t[i, 1]) == 9][0], 2:] = row
    return PowerSystem(c)


#: G9's PSS row (K, Tw, T1, T2, T3, T4, Vmax, Vmin): data16m's lead-lag and limits at 7 % of its gain
G9_LEAD_LAG_K7 = [7, 10, 0.2, 0.1, 0.2, 0.1, 0.2, -0.05]


@pytest.mark.slow
def test_paper70_g9_loses_step_on_28_29_as_the_plant_does(ps70, ps16c):
    """28-29 is data16m's own sw_con disturbance, 52-68 G16's step-up transformer: data16m survives
    both. paper70 as shipped (G9's residue-tuned PSS, K = 14 with a lag) loses G9 on 28-29 with PSSs
    alone, so the stop is right: its post-trip equilibrium is small-signal stable (every oscillatory
    mode damped by 2 % or more), the slip is large-signal, G9's field banging between its +-5 pu
    ceilings most of the time. With data16m's lead-lag shape and limits at 7 % of its gain G9 stays
    in step on both, as in data16m (plant/cases/paper70.md, "N-1 robustness": ready, not adopted)."""
    from plant.case import col_index
    from plant.linearize import linearize

    sim = Simulator(ps70, line_fault_scenario(ps70.network, 28, 29), pst_steps=True)
    with pytest.raises(RunStopped) as ei:
        sim.run(10.0)
    assert ei.value.kind == "loss_of_synchronism" and ei.value.info["machines"] == ["G9"] and 4.0 < ei.value.t < 4.6
    efd = sim.rec.vex[sim.rec.t > 0.2, 8]
    assert np.mean(np.abs(efd) >= 4.99) > 0.9          # at a ceiling 95 % of the time (with the K = 7 lead-lag: 13 %)
    c = ps70.case.copy()
    c.tables["line"][line_rows_for_corridor(c, 28, 29), col_index("line", "status")] = 0.0
    lam = np.linalg.eigvals(linearize(PowerSystem(c)).A)
    osc = lam[lam.imag > 0.5]
    assert lam.real.max() < 1e-6 and (-osc.real / np.abs(osc)).min() > 0.02
    ps = _with_g9_pss(G9_LEAD_LAG_K7)
    for corridor in ((28, 29), (52, 68)):
        for p in (ps16c, ps):
            sim = Simulator(p, line_fault_scenario(p.network, *corridor), pst_steps=True)
            sim.run(10.0)
            assert sim.stopped is None and not [r for r in sim.reports if r["kind"] == "loss_of_synchronism"]


def line_rows_for_corridor(case, a, b):
    line = case.tables["line"]
    return [i for i in range(len(line)) if {int(line[i, 0]), int(line[i, 1])} == {a, b}][:1]


@pytest.mark.slow
def test_45_51_is_a_transfer_limit_of_the_operating_point(ps70):
    """45-51 carries 6.9 pu of A5's 40 pu export toward NYPS. Once it is out the grid has no steady
    state at the nominal loads (the power flow has no solution), until 3 pu of A5's output (7.5 %)
    is taken up in NYPS (by the swing bus, G13); the plant with PSSs alone loses NETS + NYPS
    (G1-G13) against the external areas (the stop is right). data16m survives it only under PST's
    semantics (an algebraic exciter's field unclipped, an open line's charging kept): with the
    exciter limits acting on the machines and the open line dead, as in paper70, it loses G1-G13 too."""
    from plant.case import col_index
    from plant.errors import ConvergenceError
    from plant.powerflow import solve_power_flow

    c = load_case("paper70")
    c.tables["line"][line_rows_for_corridor(c, 45, 51), col_index("line", "status")] = 0.0
    bus = c.tables["bus"]
    k68 = int(np.flatnonzero(bus[:, 0] == 68)[0])
    assert bus[k68, col_index("bus", "Pg")] == pytest.approx(40.0)
    with pytest.raises(ConvergenceError):
        solve_power_flow(c)
    c.tables["bus"][k68, col_index("bus", "Pg")] = 0.925 * 40.0
    assert solve_power_flow(c).mismatch < 1e-8
    sim = Simulator(ps70, line_fault_scenario(ps70.network, 45, 51), pst_steps=True)
    with pytest.raises(RunStopped) as ei:
        sim.run(10.0)
    assert ei.value.info["machines"] == [f"G{g}" for g in range(1, 14)] and 3.0 < ei.value.t < 3.7
    for compat, survives in ((True, True), (False, False)):
        ps = PowerSystem(load_case("data16m"), lv_load="continuous", pst_compat=compat)
        sim = Simulator(ps, line_fault_scenario(ps.network, 45, 51), pst_steps=True)
        if survives:
            sim.run(10.0)
            assert np.abs(sim.rec.vex[:, 8]).max() > 7.0       # G9's field beyond its 5 pu ceiling
        else:
            with pytest.raises(RunStopped) as ei:
                sim.run(10.0)
            assert ei.value.info["machines"] == [f"G{g}" for g in range(1, 14)]
