"""PST's load flow (reactive limits, voltage limits, tap changers), generation at buses without a
machine, PST's initialisation checks and the at-rest check of the initial state."""
from pathlib import Path

import numpy as np
import pytest

from plant.case import col_index, load_case
from plant.errors import CaseError
from plant.network import Topology
from plant.powerflow import solve_power_flow, ybus_from_case
from plant.system import PowerSystem
from tests.conftest import SHARED

ARCHIVE = SHARED / "cases" / "pst_archive"

# swing machine at bus 1, a generator bus 3 WITHOUT a machine (PV, 0.5 pu), load at bus 2
NETGEN = """\
bus = [1 1.02 0 0   0 0   0   0 0 1;
       2 1.0  0 0   0 1.2 0.3 0 0 3;
       3 1.01 0 0.5 0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02;
        3 2 0.01 0.08 0.0];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5];
"""


def write(tmp_path: Path, text: str, name: str = "case.m") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_generation_without_machine_is_a_negative_load_and_starts_at_rest(tmp_path):
    ps = PowerSystem(load_case(write(tmp_path, NETGEN)))
    r, _ = ps.rest_residual()
    assert r < 1e-9
    # independent fact: at the initial internal voltages the dynamic network gives back every
    # load-flow bus voltage (it carries the machine-less bus's injection)
    net = ps.network.reduced(Topology())
    from plant.models.machine import rotor_phasors
    psi = rotor_phasors(ps.mac, ps.view(ps.x0, "mac"))[3]
    Vn = net.solve(psi, np.zeros(0), ps.Vn0, tol=1e-12)
    np.testing.assert_allclose(net.bus_voltages(psi, Vn)[:3], ps.pf.V, atol=1e-9)
    assert ps.network.netgen[2] == pytest.approx(0.5 + 1j * ps.pf.Qg[2])


def test_start_away_from_rest_is_refused(tmp_path):
    case = load_case(write(tmp_path, NETGEN))
    pf = solve_power_flow(case)
    pf.Pg = pf.Pg.copy()
    pf.Pg[0] += 0.05          # the machine would be initialised for 0.05 pu more than the network takes
    with pytest.raises(CaseError, match=r"not at rest: max \|dx/dt\| = .* at G1\.\w+ \(tolerance 1e-06\)"):
        PowerSystem(case, pf=pf)
    PowerSystem(case, pf=pf, check_rest=False)


def test_reactive_limit_holds_the_generator_at_its_limit(tmp_path):
    text = (NETGEN.replace("0 0 1;", "0 0 1 0 0;").replace("0 0 3;", "0 0 3 0 0;")
            .replace("3 1.01 0 0.5 0 0   0   0 0 2]", "3 1.05 0 0.5 0 0   0   0 0 2 0.1 -0.1]"))
    case = load_case(write(tmp_path, text))
    pf = solve_power_flow(case)
    assert pf.Qg[2] == pytest.approx(0.1, abs=1e-12)
    assert list(pf.at_q_limit) == [2]
    assert pf.Vm[2] < 1.05
    # independent check: the same bus as a PQ bus injecting 0.1 pu gives the same solution
    pq = case.copy()
    b = pq.tables["bus"]
    b[2, col_index("bus", "type")] = 3
    b[2, col_index("bus", "Qg")] = 0.1
    ref = solve_power_flow(pq)
    np.testing.assert_allclose(pf.V, ref.V, atol=1e-9)
    # without the limit the unit would have needed more
    free = solve_power_flow(load_case(write(tmp_path, text.replace("0.1 -0.1]", "0 0]"))))
    assert free.Qg[2] > 0.1 and free.Vm[2] == pytest.approx(1.05)


def test_tap_changer_moves_until_the_voltage_is_within_limits(tmp_path):
    # swing 1 -- transformer (tap on the from side, changer 0.8..1.2 step 0.02) -- load bus 2, Vmin 0.98
    text = """\
bus = [1 1.0 0 0 0 0   0   0 0 1 0 0 1 0 0;
       2 1.0 0 0 0 2.0 1.0 0 0 3 0 0 1 1.1 0.98];
line = [1 2 0.0 0.1 0.0 1.0 0 1.2 0.8 0.02];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5];
"""
    case = load_case(write(tmp_path, text))
    fixed = solve_power_flow(load_case(write(tmp_path, text.replace("1.2 0.8 0.02", "0 0 0").replace("1.1 0.98", "0 0"), "fixed.m")))
    assert fixed.Vm[1] < 0.98 and fixed.taps is None      # the limit is not met at tap 1
    pf = solve_power_flow(case)
    tap = pf.taps[0]
    assert pf.Vm[1] > 0.98
    k = (1.0 - tap) / 0.02
    assert k == pytest.approx(round(k)) and tap >= 0.8         # a whole number of steps down
    # one step less would leave bus 2 below its limit (PST moves one step per solution)
    prev = load_case(write(tmp_path, text.replace("1.0 0 1.2 0.8 0.02", f"{tap + 0.02:.6f} 0 0 0 0")
                                .replace("1.1 0.98", "0 0"), "prev.m"))
    assert solve_power_flow(prev).Vm[1] <= 0.98
    # and the dynamic network uses the solved tap
    ps = PowerSystem(case)
    assert ps.case.tables["line"][0, col_index("line", "tap")] == pytest.approx(tap)
    Y = ybus_from_case(ps.case)
    S = pf.V * np.conj(Y @ pf.V)
    assert S[1] == pytest.approx(-2.0 - 1.0j, abs=1e-9)


def _archive(name: str) -> Path:
    p = ARCHIVE / name
    if not p.exists():
        pytest.skip(f"{p} not available (the PST 3.0 archive in the shared folder)")
    return p


def test_datane_refused_as_pst_refuses_it():
    with pytest.raises(CaseError, match=r"exciter of G2 \(IEEE DC1\): initial V_R = 5\.\d+ pu exceeds its "
                                        r"upper limit VRmax = 5 pu"):
        PowerSystem(load_case(_archive("datane.m")))


@pytest.mark.parametrize("name", ["d2a_sub.m", "d2a_tra.m", "d2a_em.m"])
def test_d2a_swing_bus_without_machine_starts_at_rest(name):
    ps = PowerSystem(load_case(_archive(name)))
    assert ps.rest_residual()[0] < 1e-9
    assert abs(ps.network.netgen[ps.bus_idx[101]]) > 0     # bus 101: the swing bus, no machine
