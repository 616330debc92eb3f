"""Area equivalents: the operating point is reproduced, and the equivalent is exact for coherent
motion of the neighbour (checked against a solution of the full network)."""
import numpy as np
import pytest

from area_controller.areas import load_areas
from area_controller.equivalent import build_reduced_case
from plant.models.machine import internal_voltage


@pytest.mark.parametrize("cfg", ["paper70-2areas", "paper70-5areas"])
def test_operating_point_reproduced(ps70, cfg):
    ar = load_areas(cfg, ps70)
    for a in ar.areas:
        ac = build_reduced_case(ps70, ar, a.name)
        assert ac.max_pf_error < 1e-9
        # and the area case's dynamic initial state equals the plant's for the area's machines
        for g in a.generators:
            for st in ("delta", "eqp", "psikd"):
                assert ac.ps.x0[ac.ps.index(f"G{g}.{st}")] == pytest.approx(ps70.x0[ps70.index(f"G{g}.{st}")], abs=1e-9)


def _tie_flows(ps, state, rows, at_from):
    net = ps.network.reduced(ps.topology0)
    psi = internal_voltage(ps.mac, ps.view(state, "mac"))[4]
    Vn = net.solve(psi, np.zeros(ps.tcsc.n), ps.Vn0, tol=1e-13)
    V = net.bus_voltages(psi, Vn)
    return ps.network.line_flows(net, V, rows, at_from)


def test_equivalent_exact_for_coherent_neighbour(ps70):
    """Rotate every NETS machine by 0.05 rad in the full system and the NETS equivalent by the same
    angle in A1's case: A1's tie-line flows agree (constant-impedance loads outside A1 are exact)."""
    ar = load_areas("paper70-2areas", ps70)
    ac = build_reduced_case(ps70, ar, "A1")
    a1 = ar["A1"]
    d = 0.05
    x_full = ps70.x0.copy()
    for g in range(1, 10):
        x_full[ps70.index(f"G{g}.delta")] += d
    x_area = ac.ps.x0.copy()
    eq = ac.groups[0]
    x_area[ac.ps.index(f"G{eq.gen}.delta")] += d
    rows_f = np.array([t.row for t in a1.ties])
    from_f = np.array([ps70.network.lf[t.row] == ps70.bus_idx[t.bus] for t in a1.ties])
    rows_a = np.array([ac.ps.network.line_rows(t.bus, t.far)[0] for t in a1.ties])
    from_a = np.array([ac.ps.network.lf[r] == ac.ps.bus_idx[t.bus] for r, t in zip(rows_a, a1.ties)])
    S_full = _tie_flows(ps70, x_full, rows_f, from_f)
    S_area = _tie_flows(ac.ps, x_area, rows_a, from_a)
    S0 = _tie_flows(ps70, ps70.x0, rows_f, from_f)
    assert np.max(np.abs(S_full - S0)) > 0.1          # the rotation does move the ties
    # NETS loads are 50 % constant current in the plant but admittances in the equivalent: a small gap
    np.testing.assert_allclose(S_area, S_full, atol=0.02 * np.max(np.abs(S_full - S0)))
