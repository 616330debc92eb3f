"""Power flow against an independent Newton-Raphson solution, and power balance."""
import numpy as np

from plant.powerflow import solve_power_flow, ybus_from_case
from tests.conftest import read_table


def test_matches_reference(data16m):
    ref = read_table("loadflow_data16m.csv")
    pf = solve_power_flow(data16m)
    assert pf.mismatch < 1e-10
    # the reference is printed to 6-7 significant digits
    np.testing.assert_allclose(pf.Vm, ref["V_pu"], atol=2e-6)
    np.testing.assert_allclose(pf.theta_deg, ref["theta_deg"], atol=2e-6)
    np.testing.assert_allclose(pf.Pg, ref["Pg_pu"], atol=2e-6)
    np.testing.assert_allclose(pf.Qg, ref["Qg_pu"], atol=2e-6)


def test_power_balance(data16m):
    """Generation = load + losses, where losses come from the branch currents (conservation)."""
    pf = solve_power_flow(data16m)
    Y = ybus_from_case(data16m)
    S_inj = pf.V * np.conj(Y @ pf.V)
    assert np.isclose(S_inj.sum().real, pf.Pg.sum() - pf.Pl.sum(), atol=1e-9)
    # losses are positive and a small fraction of the load (1.75 pu of 182 pu here)
    loss = pf.Pg.sum() - pf.Pl.sum()
    assert 1.5 < loss < 2.0
