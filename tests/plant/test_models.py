"""Device models against independent facts: equilibrium, textbook transfer functions, known limits."""
import numpy as np
import pytest

from plant.models import pss as pssm
from plant.models import tcsc as tcscm
from plant.models.load import nc_current, nc_jacobian_blocks
from tests.conftest import read_table


def test_initial_state_is_equilibrium(ps16):
    net = ps16.network.reduced(ps16.topology0)
    dx, ev = ps16.evaluate(ps16.x0.copy(), ps16.u0, net, ps16.Vn0)
    assert np.max(np.abs(dx)) < 1e-9
    # the network solution reproduces the load flow at every bus
    V = net.bus_voltages(ev.psi, ev.Vn)[: ps16.case.n("bus")]
    np.testing.assert_allclose(V, ps16.pf.V, atol=1e-10)
    # electrical power equals the load-flow generation; T_e = P_e + ra i^2 (machine base)
    np.testing.assert_allclose(ev.alg.pelect, ps16.pf.Pg[ps16.mac.bus], atol=1e-9)


def test_machine_initial_conditions(ps16):
    ref = read_table("machine_init_data16m.csv")
    x = ps16.view(ps16.x0, "mac")
    np.testing.assert_allclose(np.degrees(x[0]), ref["delta_deg"], atol=1e-4)
    np.testing.assert_allclose(ps16.vex0, ref["Efd0_pu"], atol=1e-5)
    np.testing.assert_allclose(ps16.pm0, ref["Pm0_pu_mbase"], atol=1e-5)


def _pss_freq_response(p, w):
    """Frequency response of the pss_step equations, built from its own derivative function."""
    n = 3
    x0 = np.zeros((3, 1))
    def f(x, u):
        out = np.zeros((3, 1))
        y = pssm.pss_step(p, x.reshape(3, 1).copy(), np.array([u]), out)
        return out.ravel(), y[0]
    A = np.zeros((n, n)); B = np.zeros(n); C = np.zeros(n)
    f0, y0 = f(x0.ravel(), 0.0)
    for j in range(n):
        e = np.zeros(n); e[j] = 1e-6
        fj, yj = f(e, 0.0)
        A[:, j] = (fj - f0) / 1e-6; C[j] = (yj - y0) / 1e-6
    fu, yu = f(np.zeros(n), 1e-6)
    B = (fu - f0) / 1e-6; D = (yu - y0) / 1e-6
    return np.array([C @ np.linalg.solve(1j * wk * np.eye(n) - A, B) + D for wk in w])


def test_pss_transfer_function():
    """PST 3 convention: K sTw/(1+sTw) (1+sT1)/(1+sT2) (1+sT3)/(1+sT4)."""
    K, Tw, T1, T2, T3, T4 = 20.0, 10.0, 0.15, 0.04, 0.3, 0.05
    p = pssm.PSSParams(gen=np.array([0]), power_input=np.array([False]), K=np.array([K]), Tw=np.array([Tw]),
                       T2=np.array([T2]), T4=np.array([T4]), pot1=np.array([T1 / T2]), pot2=np.array([T3 / T4]),
                       has_T4=np.array([True]), Vmax=np.array([10.0]), Vmin=np.array([-10.0]),
                       active=np.ones((3, 1), bool))
    w = np.array([0.1, 1.0, 2 * np.pi * 0.5, 2 * np.pi * 2, 50.0])
    s = 1j * w
    exact = K * s * Tw / (1 + s * Tw) * (1 + s * T1) / (1 + s * T2) * (1 + s * T3) / (1 + s * T4)
    np.testing.assert_allclose(_pss_freq_response(p, w), exact, rtol=1e-4)


def test_pss_output_limits():
    p = pssm.PSSParams(gen=np.array([0]), power_input=np.array([False]), K=np.array([100.0]), Tw=np.array([10.0]),
                       T2=np.array([0.1]), T4=np.array([1.0]), pot1=np.array([2.0]), pot2=np.array([1.0]),
                       has_T4=np.array([False]), Vmax=np.array([0.2]), Vmin=np.array([-0.05]),
                       active=np.ones((3, 1), bool))
    out = np.zeros((3, 1))
    x = np.array([[1.0], [0.0], [0.0]])
    assert pssm.pss_step(p, x.copy(), np.array([1.01]), out)[0] == pytest.approx(0.2)
    assert pssm.pss_step(p, x.copy(), np.array([0.99]), out)[0] == pytest.approx(-0.05)


def test_tcsc_limits_and_time_constant():
    p = tcscm.TCSCParams(id=np.array([1]), K=np.array([2.0]), T=np.array([0.05]), Bmax=np.array([0.5]),
                         Bmin=np.array([-0.5]))
    out = np.zeros((1, 1))
    x = np.array([[0.0]])
    tcscm.tcsc_step(p, x, np.array([0.1]), out)
    assert out[0, 0] == pytest.approx(2.0 * 0.1 / 0.05)   # T dB/dt = K u - B
    x = np.array([[0.6]])                                 # beyond Bmax: clamped, outward derivative zero
    tcscm.tcsc_step(p, x, np.array([1.0]), out)
    assert x[0, 0] == 0.5 and out[0, 0] == 0.0


def test_constant_current_load():
    """The constant-current part keeps |I| and its power factor; below 0.5 pu it becomes an impedance."""
    S_cc = np.array([2.0 + 0.5j])
    V0 = 1.05
    SI, SP, Ylv = S_cc / V0, np.zeros(1, complex), S_cc / V0**2
    for V in (1.05 * np.exp(0.3j), 0.8 * np.exp(-0.2j)):
        I = nc_current(np.array([V]), SP, SI, Ylv, np.array([False]))
        assert abs(I[0]) == pytest.approx(abs(S_cc[0]) / V0)
        S = -np.array([V]) * np.conj(I)   # power drawn by the load
        assert np.angle(S[0]) == pytest.approx(np.angle(S_cc[0]))
    V = 0.4 * np.exp(0.1j)
    I = nc_current(np.array([V]), SP, SI, Ylv, np.array([True]))
    assert I[0] == pytest.approx(-np.conj(Ylv[0]) * V)


def test_load_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    V = (0.9 + 0.2 * rng.random(4)) * np.exp(1j * rng.random(4))
    SP = rng.random(4) + 1j * rng.random(4)
    SI = rng.random(4) + 1j * rng.random(4)
    Ylv = np.zeros(4, complex)
    lv = np.zeros(4, bool)
    d11, d12, d21, d22 = nc_jacobian_blocks(V, SP, SI, Ylv, lv)
    h = 1e-7
    Ir = (nc_current(V + h, SP, SI, Ylv, lv) - nc_current(V - h, SP, SI, Ylv, lv)) / (2 * h)
    Ii = (nc_current(V + 1j * h, SP, SI, Ylv, lv) - nc_current(V - 1j * h, SP, SI, Ylv, lv)) / (2 * h)
    np.testing.assert_allclose(d11, Ir.real, atol=1e-6)
    np.testing.assert_allclose(d21, Ir.imag, atol=1e-6)
    np.testing.assert_allclose(d12, Ii.real, atol=1e-6)
    np.testing.assert_allclose(d22, Ii.imag, atol=1e-6)
