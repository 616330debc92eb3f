"""Models the PST archive needs beyond data16m, each against an independent fact (a closed-form
transfer function, a textbook steady state or an equilibrium)."""
import numpy as np

from plant.models import governor as gov


def _lin_response(f, n, w, eps=1e-6):
    """Frequency response y/u of dx = f(x, u), y = g(x, u) (``f`` returns both), by finite differences."""
    f0, y0 = f(np.zeros(n), 0.0)
    A, C = np.zeros((n, n)), np.zeros(n)
    for j in range(n):
        e = np.zeros(n)
        e[j] = eps
        fj, yj = f(e, 0.0)
        A[:, j], C[j] = (fj - f0) / eps, (yj - y0) / eps
    fu, yu = f(np.zeros(n), eps)
    B, D = (fu - f0) / eps, (yu - y0) / eps
    return np.array([C @ np.linalg.solve(1j * wk * np.eye(n) - A, B) + D for wk in w])


def test_hydro_governor_with_negative_time_constant():
    """PST tg with T4 = -Tw, T5 = Tw/2 (d19k: -2.4, 1.2): P_m/P_ord = 1/(1+sTs) (1+sT3)/(1+sTc)
    (1 - sTw)/(1 + sTw/2), the water column's non-minimum-phase response (initial value -2)."""
    Ts, Tc, T3, T4, T5, K = 0.04, 6.0, 0.0, -2.4, 1.2, 20.0
    p = gov.GovernorParams(gen=np.array([0]), wref=np.array([1.0]), K=np.array([K]), Tmax=np.array([10.0]),
                           Ts=np.array([Ts]), Tc=np.array([Tc]), T5=np.array([T5]), a3=np.array([T3 / Tc]),
                           a4=np.array([T4 / T5]))
    x0, pref = gov.governor_init(p, np.array([1.0]))
    assert np.allclose(gov.governor_pm(p, x0), 1.0)

    def f(dx, u):
        x = x0 + dx.reshape(3, 1)
        out = np.zeros((3, 1))
        gov.governor_step(p, x, pref, np.array([1.0]), np.array([u]), out)
        return out.ravel(), gov.governor_pm(p, x)[0]

    w = np.array([0.01, 0.3, 1.0, 5.0, 100.0])
    s = 1j * w
    exact = 1 / (1 + s * Ts) * (1 + s * T3) / (1 + s * Tc) * (1 + s * T4) / (1 + s * T5)
    np.testing.assert_allclose(_lin_response(f, 3, w), exact, rtol=1e-5, atol=1e-9)


# -------------------------------------------------------------------------------- SVC, load modulation

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from plant.case import col_index, load_case  # noqa: E402
from plant.models import lmod as lmodm  # noqa: E402
from plant.models import svc as svcm  # noqa: E402
from plant.models.machine import rotor_phasors  # noqa: E402
from plant.simulator import Simulator  # noqa: E402
from plant.system import PowerSystem  # noqa: E402

# swing machine at bus 1, load at bus 2, an SVC at PV bus 3 (no machine: its Qg is the SVC's), load
# modulation at bus 2 (both buses in load_con, as PST requires)
SHUNTS = """\
bus = [1 1.02 0 0   0 0   0   0 0 1;
       2 1.0  0 0   0 1.2 0.5 0 0 3;
       3 1.01 0 0   0 0   0   0 0 2];
line = [1 2 0.01 0.1 0.02;
        3 2 0.01 0.08 0.0];
mac_con = [1 1 100 0.1 0 1.0 0.3 0.25 5 0.05 0.9 0.5 0.25 1 0.05 5];
load_con = [2 0 0 0 0; 3 0 0 0 0];
svc_con = [1 3 100 2 -1 20 0.05 0.2 1.0];
lmod_con = [1 2 100 0.2 -0.2 1 0.1];
"""


def _shunt_case(tmp_path: Path, text: str = SHUNTS):
    p = tmp_path / "shunts.m"
    p.write_text(text)
    return load_case(p)


def test_svc_regulator_transfer_function():
    """PST svc: B_cv/err = K (1 + s Tc)/(1 + s Tb) / (1 + s T)."""
    K, T, Tc, Tb = 20.0, 0.05, 0.2, 1.0
    p = svcm.SVCParams(id=np.array([1]), bus=np.array([0]), Bmax=np.array([9.0]), Bmin=np.array([-9.0]),
                       K=np.array([K]), T=np.array([T]), ll=np.array([Tc / Tb]), Tb=np.array([Tb]),
                       has_ll=np.array([True]))

    def f(dx, u):
        x = dx.reshape(2, 1).copy()
        out = np.zeros((2, 1))
        svcm.svc_step(p, x, np.array([1.0]), np.array([u]), np.array([1.0]), out)
        return out.ravel(), x[0, 0]

    w = np.array([0.05, 1.0, 5.0, 40.0])
    s = 1j * w
    np.testing.assert_allclose(_lin_response(f, 2, w), K * (1 + s * Tc) / (1 + s * Tb) / (1 + s * T), rtol=1e-5)


def test_load_modulation_transfer_function_and_limits():
    p = lmodm.LmodParams(id=np.array([1]), bus=np.array([0]), Gmax=np.array([0.2]), Gmin=np.array([-0.2]),
                         K=np.array([2.0]), T=np.array([0.1]))
    out = np.zeros((1, 1))
    x = np.zeros((1, 1))
    lmodm.lmod_step(p, x, np.array([0.05]), out)
    assert out[0, 0] == pytest.approx(2.0 * 0.05 / 0.1)          # T G' = K u - G
    x = np.array([[0.3]])
    lmodm.lmod_step(p, x, np.array([1.0]), out)
    assert x[0, 0] == 0.2 and out[0, 0] == 0.0                   # clamped, outward derivative zeroed


def test_svc_and_load_modulation_in_the_network(tmp_path):
    """Starts at rest with B_cv0 = Qg0/V0^2; an SVC susceptance B and a modulated conductance G give
    the network solution of the same case with fixed shunts G + jB at those buses (an independent
    route: the case's own bus shunts, Kron-reduced)."""
    case = _shunt_case(tmp_path)
    ps = PowerSystem(case)
    assert ps.rest_residual()[0] < 1e-9
    x0 = ps.view(ps.x0, "svc")
    assert x0[0, 0] == pytest.approx(ps.pf.Qg[2] / abs(ps.pf.V[2]) ** 2)
    x = ps.x0.copy()
    ps.view(x, "svc")[0, 0] = B = 0.7
    ps.view(x, "lmod")[0, 0] = G = 0.15
    net = ps.network.reduced(ps.topology0)
    _, ev = ps.evaluate(x, ps.u0, net, ps.Vn0, tol=1e-12)
    V = net.bus_voltages(ev.psi, ev.Vn)[:3]
    ref = case.copy()
    b = ref.tables["bus"]
    b[1, col_index("bus", "Gsh")] += G
    b[2, col_index("bus", "Bsh")] += B
    ref.tables["svc"] = np.zeros((0, 9))
    ref.tables["lmod"] = np.zeros((0, 7))
    import copy
    pf = copy.copy(ps.pf)
    pf.Qg = pf.Qg.copy()
    pf.Qg[2] = 0.0            # without the SVC nothing generates at bus 3 but its (kept) P = 0
    ps_ref = PowerSystem(ref, pf=pf, check_rest=False)
    net_ref = ps_ref.network.reduced(ps_ref.topology0)
    psi = rotor_phasors(ps.mac, ps.view(x, "mac"))[3]
    Vn_ref = net_ref.solve(psi, np.zeros(0), ps_ref.Vn0, tol=1e-12)
    np.testing.assert_allclose(V, net_ref.bus_voltages(psi, Vn_ref)[:3], atol=1e-10)


def test_svc_holds_its_droop_after_a_reference_step(tmp_path):
    """A 0.01 pu step on the SVC's input: at the new steady state the bus voltage sits on the
    regulator's droop line V = V_ref + u - B_cv/K, above its initial value."""
    ps = PowerSystem(_shunt_case(tmp_path))
    sim = Simulator(ps, None, step=0.005, monitor=[])
    sim.advance(0.2)
    sim.set_inputs(ps.input_vector({"svc_1": 0.01}))
    sim.advance(6.0)
    sim.finish()
    V = np.abs(sim.rec.V[-1, 2])
    B = sim.rec.state("SVC1.B_cv")[-1]
    assert V == pytest.approx(ps.vref_svc[0] + 0.01 - B / 20.0, abs=2e-5)
    assert V > abs(ps.pf.V[2]) + 1e-4 and B > ps.view(ps.x0, "svc")[0, 0]


# -------------------------------------------------------------------------------- ST3 exciter

from plant.models import exciter_st3 as st3m  # noqa: E402


def _st3(KG=1.0, TB=6.67, TC=1.0, TR=0.02):
    c = lambda v: np.array([v], float)  # noqa: E731
    return st3m.ST3Params(gen=np.array([0]), TR=c(TR), KA=c(7.04), TA=c(0.4), TB=c(TB), pot=c(TC / TB),
                          VRmax=c(7.57), VRmin=c(0.0), VImax=c(0.2), VImin=c(-0.2), KJ=c(200.0),
                          KP=np.array([4.365 * np.exp(1j * np.radians(20.0))]), KI=c(4.83), XL=c(0.091), KC=c(1.096),
                          Efd_max=c(6.53), KG=c(KG), VGmax=c(6.53), has_TR=np.array([True]),
                          has_TB=np.array([True]))


def test_st3_rectifier_regulation_is_continuous():
    """IEEE 421.5's three rectifier modes meet at I_N = 0.433 and 0.75 (to the 3 digits of its
    constants); F_EX falls monotonically from 1 to 0 at I_N = 1."""
    f = st3m.rectifier_regulation
    for b in (0.433, 0.75):
        assert abs(f(np.array([b - 1e-9]))[0] - f(np.array([b + 1e-9]))[0]) < 2e-3
    IN = np.linspace(0, 1.2, 241)
    F = f(IN)
    assert F[0] == 1.0 and np.all(np.diff(F) <= 1e-12) and F[-1] == 0.0 and f(np.array([1.0]))[0] == 0.0


def test_st3_equilibrium_and_regulator_transfer_function():
    """At its initial state the model is at rest and gives back E_fd0; with the supply V_B held
    (V_t, I_t, I_fd fixed) E_fd/u = KJ (1 + s TC)/(1 + s TB) KA V_B / (1 + s TA + KA KG V_B)."""
    p = _st3()
    Vt, It, efd0 = np.array([1.0 + 0.1j]), np.array([0.8 - 0.3j]), np.array([2.0])
    x0, vref = st3m.st3_init(p, efd0, Vt, It)
    out = np.zeros((3, 1))
    efd = st3m.st3_step(p, x0.copy(), vref, np.zeros(1), np.zeros(1), Vt, It, efd0, out)
    assert np.max(np.abs(out)) < 1e-12 and efd[0] == pytest.approx(2.0, abs=1e-12)
    VB = st3m.supply_voltage(p, Vt, It)[0] * st3m.rectifier_regulation(p.KC * efd0 / st3m.supply_voltage(p, Vt, It))[0]

    def f(dx, u):
        x = x0 + dx.reshape(3, 1)
        o = np.zeros((3, 1))
        e = st3m.st3_step(p, x, vref, np.array([u]), np.zeros(1), Vt, It, efd0, o)
        return o.ravel(), e[0]

    w = np.array([0.05, 0.5, 3.0, 20.0])
    s = 1j * w
    KA, TA, KJ, TB, TC = 7.04, 0.4, 200.0, 6.67, 1.0
    exact = KJ * (1 + s * TC) / (1 + s * TB) * KA * VB / (1 + s * TA + KA * 1.0 * VB)
    np.testing.assert_allclose(_lin_response(f, 3, w, eps=1e-8), exact, rtol=1e-4)


def test_st3_initialisation_errors_name_the_unit():
    p = _st3()
    with pytest.raises(ValueError, match=r"exciter of G7 \(IEEE ST3\): initial E_fd = 7 pu exceeds EFDmax = 6\.53"):
        st3m.st3_init(p, np.array([7.0]), np.array([1.0 + 0j]), np.array([0.5 + 0j]), names=["G7"])


# -------------------------------------------------------------------------------- induction motor

from plant.models import induction as indm  # noqa: E402

RS, XS, XM, RR, XR, H = 0.001, 0.1, 4.0, 0.015, 0.1, 0.6   # d2aload's motor (240 MVA)


def _motor(f1=0.1, i1=1.0, f2=0.7, i2=5.0):
    Xr = XR + XM
    wb = 2 * np.pi * 60
    c = lambda v: np.array([v], float)  # noqa: E731
    return indm.MotorParams(id=np.array([1]), bus=np.array([0]), s=c(100 / 240), rs=c(RS), Xsp=c(XS + XM * XR / Xr),
                            dX=c(XS + XM - (XS + XM * XR / Xr)), iT0=c(wb * RR / Xr), H=c(H), frac=c(0.4),
                            f1=c(f1), i1=c(i1), f2=c(f2), i2=c(i2), omega_b=wb)


def _circuit(s, V=1.0):
    """Textbook steady-state equivalent circuit: stator current and air-gap torque at slip s."""
    zr = RR / s + 1j * XR
    z = RS + 1j * XS + (1j * XM * zr) / (1j * XM + zr)
    i = V / z
    ir = i * (1j * XM) / (1j * XM + zr)
    return i, abs(ir) ** 2 * RR / s


def test_induction_motor_initial_point_is_the_equivalent_circuit():
    """The slip PST's Newton finds carries the motor's share of the bus load, and the transient
    model's steady state there is the textbook equivalent circuit (stator current, air-gap torque);
    the states are at rest."""
    p = _motor()
    V = np.array([0.98 * np.exp(0.2j)])
    x0, f1, f2, S = indm.motor_init(p, V, np.array([6.0]))
    assert S[0].real == pytest.approx(0.4 * 6.0, rel=1e-10)            # 40 % of the bus's 6 pu
    i_ref, te_ref = _circuit(x0[2, 0], abs(V[0]))
    i = indm.motor_currents(p, x0, V)
    assert abs(i[0]) == pytest.approx(abs(i_ref), rel=1e-9)
    out = np.zeros((3, 1))
    indm.motor_step(p, x0.copy(), f1, f2, i, out)
    assert np.max(np.abs(out)) < 1e-9
    te = (x0[0] * i.real + x0[1] * i.imag)[0]
    assert te == pytest.approx(te_ref, rel=1e-9)


def test_induction_motor_settles_on_the_torque_slip_curve():
    """A heavier load (f2 x 1.3) at a fixed 1 pu voltage: the motor decelerates to the slip where the
    equivalent circuit's torque meets the load's, found here by root finding."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    p = _motor()
    V = np.array([1.0 + 0j])
    x0, f1, f2, _ = indm.motor_init(p, V, np.array([5.0]))
    f2b = f2 * 1.3

    def rhs(t, y):
        x = y.reshape(3, 1)
        out = np.zeros((3, 1))
        indm.motor_step(p, x.copy(), f1, f2b, indm.motor_currents(p, x, V), out)
        return out.ravel()

    sol = solve_ivp(rhs, (0, 20), x0.ravel(), rtol=1e-10, atol=1e-12, method="LSODA")
    s_end = sol.y[2, -1]
    s_ref = brentq(lambda s: _circuit(s)[1] - (f1[0] * s ** 1.0 + f2b[0] * (1 - s) ** 5.0), 1e-4, 0.2)
    assert s_end == pytest.approx(s_ref, rel=1e-5) and s_end > x0[2, 0]


def test_induction_generator_is_the_motor_circuit_below_synchronism():
    """PST mac_igen: a negative share of power gives a negative slip where the same equivalent
    circuit delivers the power (air-gap torque negative), at rest with a constant torque."""
    p = _motor(f1=0.0, i1=0.0, f2=1.0, i2=0.0)
    V = np.array([1.01 + 0j])
    x0, f1, f2, S = indm.motor_init(p, V, np.array([-2.0]))      # 40 % of a -2 pu bus load: supplies 0.8
    assert S[0].real == pytest.approx(-0.8, rel=1e-10) and x0[2, 0] < 0
    i_ref, te_ref = _circuit(x0[2, 0], 1.01)
    i = indm.motor_currents(p, x0, V)
    assert abs(i[0]) == pytest.approx(abs(i_ref), rel=1e-9) and te_ref < 0
    out = np.zeros((3, 1))
    indm.motor_step(p, x0.copy(), f1, f2, i, out)
    assert np.max(np.abs(out)) < 1e-9


def test_induction_motor_locked_rotor_is_the_equivalent_circuit_at_slip_one():
    """Held at standstill (slip 1) at 1 pu, the transient model's fluxes settle where the textbook
    circuit puts the locked rotor: its current and its starting torque."""
    from scipy.integrate import solve_ivp

    p = _motor()
    V = np.array([1.0 + 0j])

    def rhs(t, y):
        x = np.array([[y[0]], [y[1]], [1.0]])
        out = np.zeros((3, 1))
        indm.motor_step(p, x.copy(), p.f1, p.f2, indm.motor_currents(p, x, V), out)
        return out[:2, 0]

    sol = solve_ivp(rhs, (0, 2.0), [0.0, 0.0], rtol=1e-11, atol=1e-13, method="LSODA")
    x = np.array([[sol.y[0, -1]], [sol.y[1, -1]], [1.0]])
    i = indm.motor_currents(p, x, V)
    i_ref, te_ref = _circuit(1.0)
    assert abs(i[0]) == pytest.approx(abs(i_ref), rel=1e-6)
    assert (x[0] * i.real + x[1] * i.imag)[0] == pytest.approx(te_ref, rel=1e-6)


def test_induction_motor_starts_from_standstill_to_its_running_slip():
    """A motor with share 0 (PST ind_con column 15 = 0) starts at slip 1 with no flux, takes none of
    its bus's load and keeps its load as given; at a fixed 1 pu it runs up to the slip where the
    equivalent circuit's torque meets the load's, and the torque it developed on the way equals the
    kinetic energy it gained plus the work done on its load (energy balance of the rotor)."""
    from scipy.integrate import solve_ivp
    from scipy.optimize import brentq

    p = _motor()
    p = indm.MotorParams(**{**p.__dict__, "frac": np.array([0.0])})
    V = np.array([1.0 + 0j])
    x0, f1, f2, S = indm.motor_init(p, V, np.array([5.0]))
    assert np.array_equal(x0[:, 0], [0.0, 0.0, 1.0]) and S[0] == 0 and (f1, f2) == (p.f1, p.f2)

    def rhs(t, y):
        x = y[:3].reshape(3, 1)
        out = np.zeros((3, 1))
        i = indm.motor_currents(p, x, V)
        indm.motor_step(p, x.copy(), f1, f2, i, out)
        te = (x[0] * i.real + x[1] * i.imag)[0]
        tl = f1[0] * x[2, 0] ** 1.0 + f2[0] * (1 - x[2, 0]) ** 5.0
        w = 1 - x[2, 0]
        return np.concatenate([out.ravel(), [te * w, tl * w]])

    sol = solve_ivp(rhs, (0, 10.0), [0.0, 0.0, 1.0, 0.0, 0.0], rtol=1e-10, atol=1e-12, method="LSODA")
    s_end = sol.y[2, -1]
    s_ref = brentq(lambda s: _circuit(s)[1] - (f1[0] * s + f2[0] * (1 - s) ** 5.0), 1e-4, 0.2)
    assert s_end == pytest.approx(s_ref, rel=1e-6)
    kinetic = H * (1 - s_end) ** 2          # H omega^2 [pu s, motor base], from standstill
    assert sol.y[3, -1] - sol.y[4, -1] == pytest.approx(kinetic, rel=1e-6)


def test_induction_motor_flux_eigenvalue_is_the_jacobian_of_its_equations():
    """flux_eigenvalues (the step limit of a motor start) against the finite-difference Jacobian of
    motor_step's flux equations at a fixed bus voltage, at standstill and at a running slip."""
    p = _motor()
    V = np.array([1.0 + 0j])
    for s in (1.0, 0.02):
        def f(vp):
            x = np.array([[vp[0]], [vp[1]], [s]])
            out = np.zeros((3, 1))
            indm.motor_step(p, x.copy(), p.f1, p.f2, indm.motor_currents(p, x, V), out)
            return out[:2, 0]
        x0, eps = np.array([0.3, 0.4]), 1e-7
        J = np.column_stack([(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in np.eye(2)])
        lam = np.linalg.eigvals(J)
        ref = indm.flux_eigenvalues(p, s)[0]
        assert min(abs(lam - ref)) < 1e-5 * abs(ref) and min(abs(lam - np.conj(ref))) < 1e-5 * abs(ref)
