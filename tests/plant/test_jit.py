"""The compiled Heun step (plant/jit.py) against the numpy path it stands in for: the same run
sample for sample, on both cases and both step modes, through faults, limits, input changes and a
generator trip; and the steps it must hand back really go to the numpy path."""
import numpy as np
import pytest

from plant import jit
from plant.case import load_case
from plant.scenario import Scenario, load_scenario, make_event
from plant.simulator import Simulator
from plant.system import PowerSystem

pytestmark = pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")


def _pair(ps, sc, duration, inputs=(), **kw):
    """The same run twice, numpy path and compiled step; ``inputs``: (time, {name: value}) changes."""
    recs = []
    for use in (False, True):
        sim = Simulator(ps, sc, jit=use, **kw)
        assert (sim.kernel is not None) == use
        for t, u in inputs:
            sim.advance(t)
            sim.set_inputs(ps.input_vector(u))
        sim.advance(duration)
        sim.finish()
        recs.append((sim, sim.rec))
    return recs


def _agree(ra, rb, tol=1e-9):
    assert ra.n == rb.n
    np.testing.assert_array_equal(ra.t, rb.t)
    for name in ("x", "V", "lines", "pe", "qe", "vex", "u"):
        a, b = getattr(ra, name), getattr(rb, name)
        assert np.max(np.abs(a - b)) < tol, name


def test_pst_run_with_pst_stage_ordering(ps16):
    """data16m, PST's schedule and its stage quirks (the G9 field reads the other stage's PSS output),
    fault with line trip: the compiled step takes all but the switching steps."""
    (sa, ra), (sb, rb) = _pair(ps16, load_scenario("pst-fault-bus1-trip"), 10.0, pst_steps=True)
    _agree(ra, rb)
    k = sb.kernel
    assert k.steps >= 0.99 * sb.n_steps and sb.n_steps - k.steps >= 2   # the fault and the clearing


def test_pst_compatible_case_on_uniform_steps(ps16):
    """data16m on uniform 5 ms steps: PST-compatible semantics without PST's stage ordering (the
    G9 field reads this stage's PSS output, unclipped)."""
    (sa, ra), (sb, rb) = _pair(ps16, load_scenario("pst-fault-bus1-trip"), 5.0, step=0.005)
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.99 * sb.n_steps


def test_paper70_with_inputs_and_the_tcsc(ps70):
    """paper70, uniform 5 ms, fault at bus 1, then exciter, TCSC and governor inputs switched on and
    off: every recorded quantity agrees to 1e-9."""
    u1 = {"exc_G10": 0.1, "exc_G3": -0.1, "tcsc_1": 0.1, "gov_G12": 0.05}
    u2 = {"exc_G10": -0.05, "tcsc_1": -0.1}
    (sa, ra), (sb, rb) = _pair(ps70, load_scenario("fault-bus1"), 6.0, inputs=[(1.0, u1), (2.5, u2), (4.0, {})])
    _agree(ra, rb)
    # the rest are steps with a field on its ceiling (the fault, and the +0.1 pu input on G10)
    assert sb.kernel.steps >= 0.85 * sb.n_steps
    assert set(sb.kernel.reasons) <= {"a limited state outside its limits", "TCSC moved > 0.05 pu",
                                      "no chord Jacobian yet"}
    assert np.ptp(rb.state("TCSC1.B")) > 0.01       # the TCSC really moved


def test_limits_hand_the_step_back(ps70):
    """A large exciter input drives G10's field to its 5 pu ceiling: while E_fd is on the limit the
    numpy path (its anti-windup) does the steps, and the runs still agree."""
    (sa, ra), (sb, rb) = _pair(ps70, load_scenario("flat"), 3.0, inputs=[(0.5, {"exc_G10": 1.0}), (1.5, {})])
    _agree(ra, rb)
    efd = rb.state("EXC_G10.efd")
    assert np.max(efd) == pytest.approx(5.0, abs=1e-9)
    assert sb.kernel.handed_back > 20 and sb.kernel.steps > 0.5 * sb.n_steps


def test_generator_trip_runs_on_the_numpy_path(ps70):
    """Tripped machines (frozen states) are the numpy path's: before the trip the compiled step, after
    it the numpy path, and the two runs agree."""
    sc = Scenario(name="trip-g12", events=[make_event({"t": 0.5, "kind": "trip_gen", "gen": 12})], duration=2.0)
    (sa, ra), (sb, rb) = _pair(ps70, sc, 2.0)
    _agree(ra, rb)
    assert 90 <= sb.kernel.steps <= 110 and sb.kernel.handed_back == 0   # no tries once a machine is out


def test_without_recording_and_switched_off(ps70, monkeypatch):
    """record=False ends in the same state; GRIDMPC_JIT=0 switches the compiled step off."""
    sc = load_scenario("fault-bus1")
    a = Simulator(ps70, sc, jit=False, record=False)
    b = Simulator(ps70, sc, record=False)
    assert b.kernel is not None
    a.advance(2.0)
    b.advance(2.0)
    assert np.max(np.abs(a.x - b.x)) < 1e-9
    monkeypatch.setenv("GRIDMPC_JIT", "0")
    assert not jit.enabled() and Simulator(ps70, sc).kernel is None
    monkeypatch.setenv("GRIDMPC_JIT", "1")
    assert jit.enabled()


def test_network_solver_state_matches():
    """After a run the network's solver state (prediction errors of both stages, statistics) is what
    the numpy path leaves, so a run continued on either path is the same."""
    ps = PowerSystem(load_case("paper70"))
    sc = load_scenario("fault-bus1")
    sims = []
    for use in (False, True):
        ps.network._cache.clear()
        s = Simulator(ps, sc, jit=use)
        s.advance(1.0)
        sims.append(s)
    na, nb = sims[0].net, sims[1].net
    assert na.stats["solves"] == nb.stats["solves"]
    assert abs(na.stats["iterations"] - nb.stats["iterations"]) <= 2
    assert sorted(na._pred_err) == sorted(nb._pred_err) == [0, 1]
    for slot in (0, 1):
        assert np.max(np.abs(na._pred_err[slot] - nb._pred_err[slot])) < 1e-12


def test_a_kernel_that_fails_to_build_falls_back_to_numpy(ps70, monkeypatch, caplog):
    """A broken numba (compile or cache error) costs speed, not the run: one warning, numpy path."""
    def boom(*a, **k):
        raise RuntimeError("LLVM exploded")

    monkeypatch.setattr(jit, "_broken", [])
    monkeypatch.setattr(jit.StepKernel, "_warm_up", boom)
    sim = Simulator(ps70, load_scenario("fault-bus1"))
    assert sim.kernel is None and "LLVM exploded" in caplog.text
    sim.advance(0.5)
    assert Simulator(ps70, load_scenario("flat")).kernel is None      # not tried again
    assert caplog.text.count("compiled plant step is unavailable") == 1


def test_the_network_solution_now_matches_evaluate_now(ps70):
    """Simulator.network_solution (the PMUs' read) through the compiled solve equals evaluate_now's
    at instants of a fault run, the fault and its clearing included."""
    sim = Simulator(ps70, load_scenario("fault-bus1"))
    for t in (0.05, 0.12, 0.16, 0.5, 1.3):
        sim.advance(t)
        psi, Vn = sim.network_solution()
        ev = sim.evaluate_now()
        assert np.max(np.abs(psi - ev.psi)) < 1e-12 and np.max(np.abs(Vn - ev.Vn)) < 1e-9
        if t > 0.2:
            assert jit.solution_now(sim.kernel) is not None      # the compiled solve did it


# no load_con (every load constant impedance, no retained node), classical, transient and
# subtransient machines, generation at bus 3 without a machine, an unbalanced (shunt) fault
NO_NC = """\
bus = [1 1.02 0 0   0 0   0   0 0 1;
       2 1.0  0 0   0 2.2 0.5 0 0 3;
       3 1.01 0 0.5 0 0   0   0 0 2;
       4 1.0  0 0.8 0 0   0   0 0 2;
       5 1.0  0 0.6 0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02; 3 2 0.01 0.08 0.0; 4 2 0.0 0.05 0.0; 5 2 0.0 0.06 0.0];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5;
           2 4 100 0.1 0 1.0 0.3 0    5 0    0.9 0.5 0    1 0    4;
           3 5 100 0   0 0   0.3 0    0 0    0   0   0    0 0    3];
exc_con = [0 1 0.01 50 0 0 0 5 -5];
"""


def test_case_without_nonconforming_loads(tmp_path):
    """PST files without load_con (datanp48): the compiled step covers them (no retained node, the
    network solution is Y11 psi) and agrees with the numpy path through a shunt fault."""
    p = tmp_path / "nonc.m"
    p.write_text(NO_NC)
    ps = PowerSystem(load_case(p))
    assert ps.network.reduced(ps.topology0).n == 0
    sc = Scenario(name="lg", events=[make_event({"t": 0.1, "kind": "fault", "bus": 2, "x": 0.02}),
                                     make_event({"t": 0.2, "kind": "clear_fault", "bus": 2})])
    (sa, ra), (sb, rb) = _pair(ps, sc, 2.0, step=0.005, monitor=["1-2"])
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.95 * sb.n_steps
    assert np.max(np.abs(ra.omega() - 1)) > 1e-4


# NO_NC with the network devices: an SVC at bus 6 (a PV bus without a machine), load modulation and
# a running motor at bus 2 (with a non-conforming share of its load), a motor at bus 6 that starts
# from standstill at t = 0, and an ST3 exciter on machine 2 (datasmib's)
DEVICES = NO_NC.replace("exc_con = [0 1 0.01 50 0 0 0 5 -5];",
                        """exc_con = [0 1 0.01 50 0 0 0 5 -5 0 0 0 0 0 0 0 0 0 0 0;
           3 2 0 7.04 0.4 6.67 1.0 7.57 0 0.2 -0.2 200 4.365 20 4.83 0.091 1.096 6.53 1 6.53];""").replace("""       5 1.0  0 0.6 0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02; 3 2 0.01 0.08 0.0; 4 2 0.0 0.05 0.0; 5 2 0.0 0.06 0.0];""",
                        """       5 1.0  0 0.6 0 0   0   0 0 2;
       6 1.0  0 0   0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02; 3 2 0.01 0.08 0.0; 4 2 0.0 0.05 0.0; 5 2 0.0 0.06 0.0; 6 2 0.0 0.05 0.0];""") + """\
load_con = [2 0 0 0.5 0];
svc_con = [1 6 100 1 -1 33.3 0.05 0.2 0.2];
lmod_con = [1 2 100 0.1 -0.1 10 0.02];
ind_con = [1 2 20 .001 .01 3 .009 .01 .7 0 0 0 0 0 .2;
           2 6 5 .001 .01 3 .009 .01 .7 0 0 0 0 0 0];
mld_con = [1 2 .1 1 .7 2; 2 6 .1 1 .7 2];
"""


def test_network_devices_svc_load_modulation_and_motors(tmp_path):
    """SVC, load modulation, a running motor, a motor starting from standstill and an ST3 exciter, a
    fault and the devices' inputs: the compiled step covers them and agrees with the numpy path to
    1e-9."""
    p = tmp_path / "devices.m"
    p.write_text(DEVICES)
    ps = PowerSystem(load_case(p))
    assert (ps.svc.n, ps.lmod.n, ps.mot.n, ps.st3.n, ps.starting_motors) == (1, 1, 2, 1, ["MOT2"])
    sc = Scenario(name="lg", events=[make_event({"t": 0.3, "kind": "fault", "bus": 2, "x": 0.05}),
                                     make_event({"t": 0.35, "kind": "clear_fault", "bus": 2})])
    (sa, ra), (sb, rb) = _pair(ps, sc, 1.5, inputs=[(0.6, {"svc_1": 0.02}), (0.8, {"svc_1": 0.02, "lmod_1": 0.005}),
                                                    (1.0, {"svc_1": 0.02, "lmod_1": 0.005, "exc_G2": 0.01})],
                               step=0.0025, monitor=["1-2", "6-2"])
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.9 * sb.n_steps, sb.kernel.reasons   # the rest: the SVC on a limit (the fault)
    for name, moved in (("SVC1.B_cv", 1e-3), ("LMOD1.G", 1e-3), ("MOT2.slip", 0.5), ("MOT1.slip", 1e-3),
                        ("EXC_G2.vr", 1e-3)):
        assert np.ptp(rb.state(name)) > moved, name


def test_archive_file_with_dc2_exciters_st3_and_an_svc():
    """data2a.m of the PST 3.0 archive (DC2 exciters, whose V_R limits scale with V_t, an ST3 and an
    SVC) on its own disturbance and schedule: compiled and numpy runs agree to 1e-9."""
    from plant.pst_reader import read_pst_scenario
    from tests.conftest import SHARED

    path = SHARED / "cases" / "pst_archive" / "data2a.m"
    if not path.is_file():
        pytest.skip(f"{path} not available (the PST 3.0 archive of the shared folder)")
    ps = PowerSystem(load_case(path))
    assert np.any(ps.dexc.dc2) and ps.st3.n and ps.svc.n and ps._fused is not None
    line = ps.case.tables["line"]
    (sa, ra), (sb, rb) = _pair(ps, read_pst_scenario(path), 3.0, pst_steps=True,
                               monitor=[f"{int(line[0, 0])}-{int(line[0, 1])}"])
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.5 * sb.n_steps, sb.kernel.reasons


def test_archive_file_with_a_power_input_pss():
    """d2a_pss.m (a power-input PSS, pss_con type 2, and exciter limit cycles) on its own disturbance
    and schedule: compiled and numpy runs agree to 1e-9."""
    from plant.pst_reader import read_pst_scenario
    from tests.conftest import SHARED

    path = SHARED / "cases" / "pst_archive" / "d2a_pss.m"
    if not path.is_file():
        pytest.skip(f"{path} not available (the PST 3.0 archive of the shared folder)")
    ps = PowerSystem(load_case(path))
    assert np.any(ps.pss.power_input) and ps._fused is not None
    line = ps.case.tables["line"]
    (sa, ra), (sb, rb) = _pair(ps, read_pst_scenario(path), 3.0, pst_steps=True,
                               monitor=[f"{int(line[0, 0])}-{int(line[0, 1])}"])
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.3 * sb.n_steps, sb.kernel.reasons


def test_archive_file_with_dc_exciters_without_ta():
    """data50m.m (50 machines; two DC exciters with TA = 0, an algebraic V_R) on its own disturbance
    and schedule for 2 s: compiled and numpy runs agree to 1e-9."""
    from plant.pst_reader import read_pst_scenario
    from tests.conftest import SHARED

    path = SHARED / "cases" / "pst_archive" / "data50m.m"
    if not path.is_file():
        pytest.skip(f"{path} not available (the PST 3.0 archive of the shared folder)")
    ps = PowerSystem(load_case(path))
    assert not np.all(ps.dexc.has_TA) and ps._fused is not None
    line = ps.case.tables["line"]
    (sa, ra), (sb, rb) = _pair(ps, read_pst_scenario(path), 2.0, pst_steps=True,
                               monitor=[f"{int(line[0, 0])}-{int(line[0, 1])}"])
    _agree(ra, rb)
    assert sb.kernel.steps >= 0.9 * sb.n_steps, sb.kernel.reasons
