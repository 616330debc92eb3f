"""The fused evaluation of the differential equations against the device modules it is built from."""
import numpy as np
import pytest

from plant.scenario import load_scenario
from plant.simulator import Simulator


def _both(ps, x, u, net, Vn, pss_field=None):
    fc = ps._fused
    a = ps.evaluate(x.copy(), u, net, Vn, pss_field=pss_field)
    ps._fused = None
    try:
        b = ps.evaluate(x.copy(), u, net, Vn, pss_field=pss_field)
    finally:
        ps._fused = fc
    return a, b


@pytest.mark.parametrize("case", ["ps16", "ps70"])
def test_fused_controls_equal_the_device_modules(case, request):
    """Random states around a swing and random inputs, with and without PST's separate field PSS
    signal: derivatives, field voltages, mechanical powers and PSS outputs agree to rounding."""
    ps = request.getfixturevalue(case)
    assert ps._fused is not None
    sim = Simulator(ps, load_scenario("fault-bus1"), step=0.005)
    sim.run(1.0)
    rng = np.random.default_rng(7)
    checked = 0
    for k in range(12):
        x = sim.x + rng.normal(0, 1e-3, ps.n_states)
        u = rng.normal(0, 0.05, ps.n_inputs)
        pf = rng.normal(0, 0.01, ps.pss.n) if k % 2 else None
        if not ps._fused.within_limits(x, ps.eterm0):
            continue
        (d1, e1), (d2, e2) = _both(ps, x, u, sim.net, sim.Vn, pf)
        scale = 1.0 + np.abs(d2).max()
        np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-12 * scale)
        # field voltages are gains up to KA = 200 on differences of ~1 pu signals: rounding ~1e-12
        np.testing.assert_allclose(e1.vex, e2.vex, rtol=0, atol=1e-10)
        np.testing.assert_allclose(e1.pm, e2.pm, rtol=0, atol=1e-11)
        np.testing.assert_allclose(e1.pss_out, e2.pss_out, rtol=0, atol=1e-11)   # gains up to 25
        checked += 1
    assert checked >= 10
    # the PSS outputs really are limited inside the fused stage 1
    x = sim.x.copy()
    x[ps.slices["pss"]] = 0.0
    w = ps.view(x, "mac")[1]
    w[ps.pss.gen] += 0.05                       # a speed step far beyond what the PSS can follow
    (d1, e1), (d2, e2) = _both(ps, x, ps.u0, sim.net, sim.Vn)
    assert np.all(np.abs(e1.pss_out) == pytest.approx(ps.pss.Vmax, rel=1e-12))
    np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-12 * (1.0 + np.abs(d2).max()))


def test_a_state_beyond_its_limits_takes_the_device_modules(ps70):
    """E_fd above its ceiling: the fused form does not apply; evaluate clamps it in place and
    zeroes the outward derivative exactly as the exciter module does."""
    x = ps70.x0.copy()
    i = ps70.index("EXC_G10.efd")
    x[i] = ps70.sexc.Efd_max[list(ps70.sexc.gen).index(9)] + 1.0
    assert not ps70._fused.within_limits(x)
    net = ps70.network.reduced(ps70.topology0)
    u = ps70.u0.copy()
    u[ps70.input_index["exc_G10"]] = 0.1        # pushes E_fd further up
    x1 = x.copy()
    dx, ev = ps70.evaluate(x1, u, net, ps70.Vn0)
    assert x1[i] == ps70.sexc.Efd_max[list(ps70.sexc.gen).index(9)] and dx[i] == 0.0


def test_fused_with_st3_and_network_devices_equals_the_device_modules(tmp_path):
    """An ST3 exciter (its field voltage a signal of the machines' stage), an SVC, load modulation
    and motors (their rows left to their modules): the fused evaluation equals the modules'."""
    from plant.case import load_case
    from plant.system import PowerSystem
    from tests.plant.test_jit import DEVICES

    p = tmp_path / "devices.m"
    p.write_text(DEVICES)
    ps = PowerSystem(load_case(p))
    assert ps._fused is not None and ps.st3.n == 1
    net = ps.network.reduced(ps.topology0)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(8):
        x = ps.x0 + rng.normal(0, 1e-3, ps.n_states) * ps.active
        u = rng.normal(0, 0.01, ps.n_inputs)
        if not ps._fused.within_limits(x, ps.eterm0):
            continue
        (d1, e1), (d2, e2) = _both(ps, x, u, net, ps.Vn0)
        np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-11 * (1.0 + np.abs(d2).max()))
        np.testing.assert_allclose(e1.vex, e2.vex, rtol=0, atol=1e-11)
        checked += 1
    assert checked >= 6


def test_dc2_limits_scale_with_the_terminal_voltage(tmp_path):
    """A DC2 exciter (exc_con type 2): inside its limits times V_t the fused evaluation equals the
    modules'; a V_R inside VRmax but above VRmax V_t is outside (the modules' anti-windup)."""
    from plant.case import load_case
    from plant.system import PowerSystem
    from tests.plant.test_jit import NO_NC

    p = tmp_path / "dc2.m"
    p.write_text(NO_NC.replace("exc_con = [0 1 0.01 50 0 0 0 5 -5];",
                               "exc_con = [2 1 0.01 46.0 0.06 0 0 5.0 -5.0 0.0 0.46 3.1 0.33 2.3 0.1 0.1 1.0];"))
    ps = PowerSystem(load_case(p))
    assert ps.dexc.dc2[0] and ps._fused is not None
    net = ps.network.reduced(ps.topology0)
    (d1, e1), (d2, e2) = _both(ps, ps.x0.copy(), ps.u0, net, ps.Vn0)
    np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-12)
    et = ps.eterm0[ps.dexc.gen[0]]
    vr = ps.slices["dexc"].start + 2
    x = ps.x0.copy()
    x[vr] = 0.5 * (ps.dexc.VRmax[0] + ps.dexc.VRmax[0] * et)      # between VRmax V_t and VRmax
    assert (ps.dexc.VRmax[0] * et < x[vr] < ps.dexc.VRmax[0]) or (ps.dexc.VRmax[0] < x[vr] < ps.dexc.VRmax[0] * et)
    assert ps._fused.within_limits(x, ps.eterm0) == (x[vr] <= ps.dexc.VRmax[0] * et)
    assert not ps._fused.within_limits(ps.x0, None)


def test_power_input_pss_reads_the_electrical_power(tmp_path):
    """A power-input PSS (pss_con type 2): its input is the machine's P_e (machine base), a signal of
    the fused stage 1; random states around the initial point: fused equals the modules."""
    from plant.case import load_case
    from plant.system import PowerSystem
    from tests.plant.test_jit import NO_NC

    p = tmp_path / "ppss.m"
    p.write_text(NO_NC + "pss_con = [2 1 0.5 10 0.05 0.02 0.05 0.02 0.2 -0.2];\n")
    ps = PowerSystem(load_case(p))
    assert ps.pss.power_input[0] and ps._fused is not None
    net = ps.network.reduced(ps.topology0)
    rng = np.random.default_rng(5)
    for _ in range(6):
        x = ps.x0 + rng.normal(0, 1e-3, ps.n_states) * ps.active
        (d1, e1), (d2, e2) = _both(ps, x, ps.u0, net, ps.Vn0)
        np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-11 * (1.0 + np.abs(d2).max()))
        np.testing.assert_allclose(e1.pss_out, e2.pss_out, rtol=0, atol=1e-12)
    assert np.any(np.abs(e1.pss_out) > 1e-6)      # the perturbed P_e reaches the PSS output


def test_dc_exciter_without_ta_has_an_algebraic_regulator(tmp_path):
    """A DC1 exciter with TA = 0 (data50m's): V_R = clip(KA V_A) algebraic; fused equals the
    modules', also with V_R clipped (a large voltage error)."""
    from plant.case import load_case
    from plant.system import PowerSystem
    from tests.plant.test_jit import NO_NC

    p = tmp_path / "dc_nota.m"
    p.write_text(NO_NC.replace("exc_con = [0 1 0.01 50 0 0 0 5 -5];",
                               "exc_con = [1 1 0.01 46.0 0 0 0 5.0 -5.0 0.0 0.46 3.1 0.33 2.3 0.1 0.1 1.0];"))
    ps = PowerSystem(load_case(p))
    assert not ps.dexc.has_TA[0] and ps._fused is not None and ps._fused.n_v == 1
    net = ps.network.reduced(ps.topology0)
    rng = np.random.default_rng(11)
    for k in range(6):
        x = ps.x0 + rng.normal(0, 1e-3, ps.n_states) * ps.active
        u = np.full(ps.n_inputs, 0.5 if k % 2 else 0.0)       # 0.5 pu error: KA V_A far beyond VRmax
        (d1, e1), (d2, e2) = _both(ps, x, u, net, ps.Vn0)
        np.testing.assert_allclose(d1, d2, rtol=0, atol=1e-11 * (1.0 + np.abs(d2).max()))
    x = ps.x0.copy()
    (d0, _), _ = _both(ps, x, ps.u0, net, ps.Vn0)
    assert np.max(np.abs(d0)) < 1e-8                            # at rest
