"""Controllers after a line trip: the post-switching system (lines at status 0, its own power
flow), the tie lines it leaves, and the closed loop with and without rebuilt models."""
import numpy as np
import pytest

from gridmpc.measured_modes import first_damping

from area_controller.areas import load_areas
from gridmpc.control import rebuild_for_topology
from gridmpc.runner import run_closed_loop
from plant.network import Topology
from plant.scenario import load_scenario
from area_controller.build import build_controllers
from area_controller.schemes import MPCSettings


def _topo_out(ps, a, b):
    return Topology(lines_out=frozenset(ps.network.line_rows(a, b)))


def test_post_switching_system_has_the_tripped_network(ps70):
    """ps.after(topo) is the case with the tripped line at status 0: its network is the original one
    with the line out, there is no flow on the line at its power flow, and the areas lose that tie."""
    topo = _topo_out(ps70, 8, 9)
    post = ps70.after(topo)
    assert post is not None and post is ps70.after(topo)            # cached
    assert ps70.after(Topology()) is ps70 and post.after(Topology()) is ps70
    r = ps70.network.line_rows(8, 9)[0]
    assert post.case.col("line", "status")[r] == 0 and ps70.case.col("line", "status")[r] == 1
    a, b = post.network.reduced(Topology()), ps70.network.reduced(topo)
    # the lines: the same two-ports, the tripped one zero
    for k, (ya, yb) in enumerate(zip((post.network.yff, post.network.yft), (ps70.network.yff, ps70.network.yft))):
        assert ya[r] == 0 and yb[r] != 0
        np.testing.assert_array_equal(np.delete(ya, r), np.delete(yb, r))
    # the reduced networks agree up to the constant-impedance loads, which are converted at the new
    # power flow's voltages (a known approximation of the post-trip operating point: < 0.1 %)
    for name in ("Y11", "Y12", "Y21", "Y22"):
        A, B = getattr(a, name), getattr(b, name)
        assert np.max(np.abs(A - B)) < 1e-3 * np.max(np.abs(B)), name
    # the line carries nothing at the new operating point; the rest of the transfer moved over
    S = post.network.line_flows(a, post.pf.V, np.array([r]), np.array([True]))
    assert S[0] == 0
    r12 = np.array(ps70.network.line_rows(1, 69))           # tie 1-2 (its segment at bus 1)
    p_pre = ps70.network.line_flows(b, ps70.pf.V, r12, np.array([True]))[0].real
    p_post = post.network.line_flows(a, post.pf.V, r12, np.array([True]))[0].real
    assert p_pre == pytest.approx(-0.96, abs=0.01) and p_post < p_pre - 0.05   # more NYPS -> NETS over 1-2
    ties = {(t.bus, t.far) for area in load_areas("paper70-2areas", post).areas for t in area.ties}
    assert (8, 9) not in ties and (9, 8) not in ties and len(ties) == 2 * 2
    assert len({(t.bus, t.far) for area in load_areas("paper70-2areas", ps70).areas for t in area.ties}) == 2 * 3


def test_no_rebuild_while_a_fault_is_on_or_a_machine_is_out(ps70):
    b = build_controllers(ps70, "implicit", "paper70-2areas", MPCSettings())
    on = Topology(faults=frozenset({(ps70.bus_idx[1], 1e-7)}))
    new, note = rebuild_for_topology(ps70, on, b, "implicit", "paper70-2areas", MPCSettings())
    assert new is None and "fault on" in note
    new, note = rebuild_for_topology(ps70, Topology(gens_out=frozenset({3})), b, "implicit", "paper70-2areas",
                                     MPCSettings())
    assert new is None and "no steady state" in note
    # islanding G1 (its bus 53 hangs on one line): no power flow, so no rebuild, and no crash
    island = Topology(lines_out=frozenset(ps70.network.line_rows(53, 2)))
    assert ps70.after(island) is None
    new, note = rebuild_for_topology(ps70, island, b, "implicit", "paper70-2areas", MPCSettings())
    assert new is None and "island" in note
    new, note = rebuild_for_topology(ps70, _topo_out(ps70, 8, 9), b, "implicit", "paper70-2areas", MPCSettings())
    assert new is not None and "8-9" in note
    assert [len(x.area.ties) for x in new] == [2, 2] and [len(x.area.ties) for x in b] == [3, 3]


@pytest.mark.slow
@pytest.mark.parametrize("scheme", ["central", "implicit", "coord2"])
def test_rebuilt_models_damp_the_swing_after_a_tie_trip(ps70, scheme):
    """Loss of tie 8-9: with the models of the intact grid the MPCs destabilize the inter-area mode
    (the distributed ones until the voltages collapse); rebuilt at the next control instant for the
    grid without the line, every scheme more than halves J_omega against the PSSs alone and damps
    the tie swing (zeta of P_1_2 4 % -> > 30 %)."""
    sc = load_scenario("trip-tie-8-9")
    none = run_closed_loop(ps70, sc, "none", 20.0).summary
    s = run_closed_loop(ps70, sc, scheme, 20.0).summary
    assert s["model_updates"] == [{"t": pytest.approx(0.1), "note": "models rebuilt for lines out: 8-9",
                                   "rebuilt": True}]
    assert s["J_omega"] < 0.5 * none["J_omega"]
    assert first_damping(s["modes_measured"], "P_1_2")[0] > 0.3 > first_damping(none["modes_measured"], "P_1_2")[0]
    assert s["qp_failures"] == 0


@pytest.mark.slow
def test_a_generator_trip_stops_the_controllers_unless_told_to_keep_going(ps70):
    """Tripping G12 (NYPS, 13.5 pu) with the models of the intact grid makes the MPCs collapse the
    voltages; by default they stop at the trip and the run is the PSSs-alone run from then on. With
    "keep" on the milder G5 trip they go on (J_omega below the PSSs', mostly by holding the
    frequency up through lower voltages)."""
    from plant.errors import SimulationError
    from plant.scenario import Scenario, make_event

    def trip(g):
        return Scenario(name=f"trip-g{g}", events=[make_event({"t": 0.1, "kind": "trip_gen", "gen": g})],
                        duration=6.0)

    none = run_closed_loop(ps70, trip(12), "none", 6.0).summary
    s = run_closed_loop(ps70, trip(12), "coord2", 6.0).summary
    assert s["model_updates"][0]["note"].startswith("G12 tripped or islanded: the model no longer fits the grid")
    assert s["J_omega"] == pytest.approx(none["J_omega"], rel=0.05)     # only 0.1 s of MPC before the trip
    with pytest.raises(SimulationError):
        run_closed_loop(ps70, trip(12), "coord2", 6.0, after_gen_trip="keep")
    keep = run_closed_loop(ps70, trip(5), "coord2", 6.0, after_gen_trip="keep").summary
    assert keep["model_updates"] == [] and keep["J_omega"] < run_closed_loop(ps70, trip(5), "none", 6.0).summary["J_omega"]
    with pytest.raises(ValueError, match="after_gen_trip"):
        run_closed_loop(ps70, trip(5), "coord2", 1.0, after_gen_trip="maybe")


@pytest.mark.slow
def test_a_fault_cleared_by_a_line_trip_rebuilds_once_the_line_is_out(ps70):
    """pst-fault-bus1-trip: the models wait while the fault is on (0.10-0.15 s) and the line hangs on
    one end (0.15-0.20 s), rebuild once it is out (0.20 s); coord2 then halves J_omega against the
    PSSs alone (with the initial models it collapses the voltages)."""
    sc = load_scenario("pst-fault-bus1-trip")
    s = run_closed_loop(ps70, sc, "coord2", 10.0).summary
    assert [(round(u["t"], 2), u["note"]) for u in s["model_updates"]] == [(0.2, "models rebuilt for lines out: 1-69")]
    assert s["J_omega"] < 0.6 * run_closed_loop(ps70, sc, "none", 10.0).summary["J_omega"]



@pytest.mark.slow
def test_controllers_stop_where_no_model_fits_the_grid(ps70):
    """A switching that islands a unit (52-68: G16 alone on bus 68) or leaves a grid without a steady
    state (45-51: no power flow at the nominal loads) stops the controllers, PSSs only, as a generator
    trip does: their models hold the intact grid and cannot be rebuilt. On 45-51 coord2 then ends as
    the PSSs alone do (G1-G13 slip at the same instant), where with the intact models kept
    (--after-gen-trip keep) it made them slip 0.7 s earlier."""
    from plant.scenario import line_fault_scenario

    res = run_closed_loop(ps70, line_fault_scenario(ps70.network, 52, 68), "coord2", 0.5)
    assert res.summary["model_updates"][0]["t"] == pytest.approx(0.2)
    assert res.summary["model_updates"][0]["note"].startswith("G16 tripped or islanded: the model no longer fits")
    sc = line_fault_scenario(ps70.network, 45, 51, duration=4.0)
    ends = {}
    for scheme, keep in (("none", "stop"), ("coord2", "stop"), ("coord2", "keep")):
        r = run_closed_loop(ps70, sc, scheme, 4.0, after_gen_trip=keep, on_stop="record")
        assert r.stopped is not None and r.stopped.kind == "loss_of_synchronism"
        ends[scheme, keep] = r.stopped.t
        if scheme == "coord2" and keep == "stop":
            notes = [u["note"] for u in r.summary["model_updates"]]
            assert any(n.startswith("the grid after this switching has no steady state") for n in notes)
    assert ends["coord2", "stop"] == pytest.approx(ends["none", "stop"], abs=0.02)
    assert ends["coord2", "keep"] < ends["none", "stop"] - 0.3
