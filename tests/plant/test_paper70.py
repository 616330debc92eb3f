"""The paper's case: structure, and the mode table it is tuned to (plant/cases/paper70.md)."""
import numpy as np
import pytest

from plant.linearize import classify_modes, linearize, modal_analysis
from plant.scenario import load_scenario
from plant.simulator import Simulator
from tests.conftest import PAPER_AREAS5


def test_structure(ps70):
    c = ps70.case
    assert c.n("bus") == 70 and {69, 70} <= set(c.bus_numbers.tolist())
    assert c.n("tcsc") == 1 and c.n("governor") == 16 and c.n("pss") == 16
    assert c.n("exciter_static") + c.n("exciter_dc") == 16
    assert not ps70.pst_compat
    # inputs: one exciter input per generator plus the TCSC (and the governors')
    assert [n for n in ps70.input_names if n.startswith("exc_")] == [f"exc_G{g}" for g in range(1, 17)]
    assert "tcsc_1" in ps70.input_names
    # the governors hold P_m0 below their limit
    assert np.all(ps70.pm0[ps70.gov.gen] < ps70.gov.Tmax)


def test_mode_table(ps70):
    md = modal_analysis(linearize(ps70), ps70.gen_numbers)
    assert md.eigenvalues.real.max() < 1e-6                     # stable (the zero is the angle reference)
    modes = classify_modes(md, PAPER_AREAS5)
    local = [m for m in modes if m.kind == "local"]
    assert len(local) >= 10
    assert min(m.damping for m in local) >= 0.05
    nn = [m for m in modes if m.kind == "inter-area" and set(m.between) == {"NETS", "NYPS"}]
    assert len(nn) == 1
    assert 0.02 <= nn[0].damping <= 0.06 and 0.6 < nn[0].freq_hz < 0.8


def test_flat_and_fault_recovery(ps70):
    rec = Simulator(ps70, load_scenario("flat"), step=0.01).run(10.0)
    assert np.max(np.abs(rec.omega() - 1.0)) < 1e-7
    rec = Simulator(ps70, load_scenario("fault-bus1"), step=0.005).run(20.0)
    w = rec.omega()
    assert np.max(np.abs(w - 1)) > 1e-3                         # a real disturbance
    assert np.max(np.abs(w[rec.t > 18] - 1)) < 2e-4             # governors bring the frequency back
    p12 = rec.line("1-2").real
    assert np.ptp(p12[rec.t > 15]) < 0.4 * np.ptp(p12[(rec.t > 1) & (rec.t < 6)])   # the swing decays


@pytest.mark.parametrize("u", [0.05, -0.05])
def test_tcsc_input_changes_tie_flow(ps70, u):
    sim = Simulator(ps70, None, step=0.01)
    sim.set_inputs({"tcsc_1": u})
    rec = sim.run(1.0)
    B = rec.state("TCSC1.B")
    assert B[-1] == pytest.approx(50 * u, rel=0.01)              # K u after a few T = 0.05 s
    p = rec.line("1-2").real
    # B > 0 reduces the compensation: less power through the line (|P| falls)
    assert (abs(p[-1]) - abs(p[0])) * np.sign(u) < 0
