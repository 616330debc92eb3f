"""The schemes end to end on paper70, the safety fallbacks, and the ordering of the results."""
import numpy as np
import pytest

from area_controller.build import build_controllers
from area_controller.errors import MPCError
from area_controller.schemes import SCHEMES, MPCSettings
from gridmpc.runner import run_closed_loop
from plant.errors import SettingsError
from plant.scenario import load_scenario


@pytest.mark.parametrize("scheme", SCHEMES)
def test_each_scheme_runs(ps70, scheme):
    res = run_closed_loop(ps70, load_scenario("fault-bus1"), scheme, 2.0)
    s = res.summary
    assert res.rec.t[-1] == pytest.approx(2.0)
    assert s["qp_failures"] == 0
    assert s["u_max_abs"] <= 0.1 + 1e-12                      # |u| <= 0.1 on every input
    if scheme == "none":
        assert s["u_max_abs"] == 0 and not res.bundles
    else:
        assert s["u_max_abs"] > 1e-4                           # the MPC does act after the fault
        assert s["qp_solves"] == 20 * len(res.bundles)


def test_bad_settings():
    for kw in ({"Hp": 2, "Hu": 3}, {"u_max": -1}, {"feedback": "magic"}, {"dt": 0}):
        with pytest.raises(SettingsError):
            MPCSettings(**kw).validate()


def test_fallbacks(ps70, monkeypatch):
    b = build_controllers(ps70, "implicit", "paper70-2areas")[0]
    x = np.zeros(b.model.n)
    y = np.zeros(len(b.area.generators))
    info = b.mpc.step(np.full(b.model.n, np.nan), y)
    assert info.mode == "fallback" and np.all(info.u == 0) and b.mpc.stats["nonfinite"] == 1

    def boom(*a, **k):
        raise MPCError("solver exploded")
    monkeypatch.setattr(b.mpc.qp, "solve", boom)
    info = b.mpc.step(x, y)
    assert info.mode == "fallback" and np.all(info.u == 0) and b.mpc.stats["failures"] == 1
    monkeypatch.undo()
    b.mpc.settings.deadline = 0.0                      # every solve is late
    info = b.mpc.step(x + 1e-3, y)
    assert info.mode == "fallback" and b.mpc.stats["late"] == 1


def test_euler_discretization_close_to_zoh(ps70):
    z = build_controllers(ps70, "central", settings=MPCSettings())[0].model
    e = build_controllers(ps70, "central", settings=MPCSettings(discretization="euler", euler_delta=0.001))[0].model
    assert np.max(np.abs(np.linalg.eigvals(z.Ad)) - 1) < 0  # stable
    # the sub-stepped Euler map approaches the exact one (first order in delta)
    assert np.max(np.abs(e.Ad - z.Ad)) < 0.05 * np.max(np.abs(z.Ad))


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["fault-bus1", "fault-bus29", "fault-bus36"])
def test_ordering(ps70, scenario):
    """What holds on every disturbance (see the closing note for what does not): every MPC scheme
    beats PSSs alone, the centralized MPC is best, the distributed schemes reach most of its
    improvement, both coordinations lower J_tie below implicit, and on the paper's fault coord2
    also beats implicit on J_omega."""
    sc = load_scenario(scenario)
    J, T = {}, {}
    for scheme in SCHEMES:
        s = run_closed_loop(ps70, sc, scheme, 20.0).summary
        J[scheme], T[scheme] = s["J_omega"], s["J_tie"]
    for scheme in ("central", "implicit", "coord1", "coord2"):
        assert J[scheme] < 0.7 * J["none"], scheme
    assert J["central"] == min(J.values())
    for scheme in ("implicit", "coord1", "coord2"):
        imp = (J["none"] - J[scheme]) / (J["none"] - J["central"])
        assert 0.6 < imp <= 1.0, (scheme, imp)
    assert T["coord2"] < T["implicit"]
    assert T["coord1"] < T["implicit"]          # the output-error feedback lowers the tie swing too
    if scenario == "fault-bus1":                # the paper's fault: coordination II wins on both
        assert J["coord2"] < J["implicit"] and T["coord2"] < min(T[s] for s in ("implicit", "coord1"))


def test_offset_decay_shapes_the_output_error_over_the_horizon(ps70):
    """offset_decay = a: the term at horizon step i is a^(i-1) d, d being the constant form's term."""
    with pytest.raises(SettingsError):
        MPCSettings(offset_decay=1.5).validate()
    const = build_controllers(ps70, "coord2", "paper70-2areas", MPCSettings())[0].mpc
    dec = build_controllers(ps70, "coord2", "paper70-2areas", MPCSettings(offset_decay=0.5))[0].mpc
    rng = np.random.default_rng(3)
    nx, ny, nt = const.model.n, const.model.Cy.shape[0], const.model.Ct.shape[0]
    x0, x1 = rng.normal(0, 1e-3, nx), rng.normal(0, 1e-3, nx)
    y, p = rng.normal(0, 1e-3, ny), rng.normal(0, 1e-2, nt)
    for m in (const, dec):
        m.step(x0, np.zeros(ny), np.zeros(nt), t=0.0)
    d = const.offset(y, p)
    D = dec.offset(y, p).reshape(dec.settings.Hp, -1)
    assert d.shape == (ny + nt,) and np.abs(d).max() > 0
    np.testing.assert_allclose(D[0], d, rtol=1e-12)
    np.testing.assert_allclose(D[1:] / D[:-1], 0.5, rtol=1e-9)
    # and the QP sees exactly that sequence: a constant d and its explicit stacked copy agree
    r = np.zeros(const.nz)
    u_c = const.qp.solve(x1, r, d).u0
    u_s = const.qp.solve(x1, r, np.tile(d, const.settings.Hp)).u0
    np.testing.assert_allclose(u_c, u_s, atol=1e-9)


@pytest.mark.slow
def test_a_decaying_output_error_helps_coord2_on_the_papers_fault(ps70):
    """The constant offset misrepresents the neighbour's oscillating action; letting it decay
    (0.6 per 0.1 s step) lowers coord2's J_omega on fault-bus1 by about 6 % (README: results)."""
    sc = load_scenario("fault-bus1")
    c = run_closed_loop(ps70, sc, "coord2", 20.0).summary
    d = run_closed_loop(ps70, sc, "coord2", 20.0, settings=MPCSettings(offset_decay=0.6)).summary
    assert d["J_omega"] < 0.97 * c["J_omega"] and d["J_tie"] < 1.1 * c["J_tie"]
