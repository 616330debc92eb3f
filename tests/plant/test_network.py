"""Kron-reduced network against the unreduced nodal equations."""
import numpy as np

from plant.network import Topology
from plant.scenario import Event, apply_event


def test_reduced_equals_unreduced(ps16):
    """With loads linearised as admittances at the solution, the full Ybus gives the same voltages."""
    topo = Topology(faults=frozenset({(ps16.bus_idx[16], 0.05)}))
    red = ps16.network.reduced(topo)
    from plant.models.machine import internal_voltage

    psi = internal_voltage(ps16.mac, ps16.view(ps16.x0, "mac"))[4]
    Vn = red.solve(psi, np.zeros(0), ps16.Vn0, tol=1e-13)
    V = red.bus_voltages(psi, Vn)[: ps16.case.n("bus")]
    # rebuild the full nodal equations independently
    from plant.powerflow import ybus_from_case
    c = ps16.case
    nb = c.n("bus")
    Y = ybus_from_case(c).astype(complex)
    net = ps16.network
    fP, fQ, fIP, fIQ = net.frac.T
    V0 = ps16.pf.V
    Y[np.arange(nb), np.arange(nb)] += (net.Pl * (1 - fP - fIP) - 1j * net.Ql * (1 - fQ - fIQ)) / np.abs(V0) ** 2
    Y[ps16.bus_idx[16], ps16.bus_idx[16]] += -1j / 0.05
    yg = ps16.mac.y_sys
    Y[ps16.mac.bus, ps16.mac.bus] += yg
    inj = np.zeros(nb, complex)
    inj[ps16.mac.bus] += yg * psi
    # non-conforming load currents at the solution voltages
    S_cc = net.Pl * fIP + 1j * net.Ql * fIQ
    Inc = -np.conj(S_cc * np.abs(V) / np.abs(V0) / V)
    inj += Inc
    V_full = np.linalg.solve(Y, inj)
    np.testing.assert_allclose(V, V_full, atol=1e-9)


def test_tcsc_susceptance_is_a_series_branch():
    """A TCSC with susceptance B gives the same solution as a case with an extra branch jB."""
    from plant.case import insert_tcsc, load_case, validate
    from plant.system import PowerSystem

    c = load_case("data16m")
    insert_tcsc(c, line=(1, 2), buses=(69, 70), compensation=0.4, K=1.0, T=0.05, Bmax=10.0, Bmin=-10.0)
    ps = PowerSystem(validate(c))
    red = ps.network.reduced(ps.topology0)
    from plant.models.machine import internal_voltage

    psi = internal_voltage(ps.mac, ps.view(ps.x0, "mac"))[4]
    B = np.array([5.0])
    Vn = red.solve(psi, B, ps.Vn0, tol=1e-13)
    # the same network with the TCSC susceptance moved into the Y22 matrix
    f, t = red.tcsc_f[0], red.tcsc_t[0]
    Y22 = red.Y22.copy()
    Y22[f, f] += 1j * B[0]; Y22[t, t] += 1j * B[0]; Y22[f, t] -= 1j * B[0]; Y22[t, f] -= 1j * B[0]
    import dataclasses

    red2 = dataclasses.replace(red, Y22=Y22, _Jinv=None, stats={"solves": 0, "iterations": 0, "jacobians": 0})
    Vn2 = red2.solve(psi, np.zeros(1), ps.Vn0, tol=1e-13)
    np.testing.assert_allclose(Vn, Vn2, atol=1e-10)
    assert np.max(np.abs(Vn - ps.Vn0)) > 2e-4  # the TCSC does change the solution


def test_open_line_end_keeps_far_end_energised(ps16):
    net = ps16.network
    ev = Event(0.1, "open_line_end", (("bus", 1), ("line", (1, 2))))
    topo = apply_event(Topology(), ev, net, ps16.gen_idx)
    red = net.reduced(topo)
    from plant.models.machine import internal_voltage
    psi = internal_voltage(ps16.mac, ps16.view(ps16.x0, "mac"))[4]
    Vn = red.solve(psi, np.zeros(0), ps16.Vn0)
    Vall = red.bus_voltages(psi, Vn)
    rows = np.array(net.line_rows(1, 2))
    S_near = net.line_flows(red, Vall, rows, np.array([True]))
    S_far = net.line_flows(red, Vall, rows, np.array([False]))
    assert S_near[0] == 0                    # the open end carries nothing
    assert S_far[0].imag < -0.2              # the far end feeds the line charging (reactive)
