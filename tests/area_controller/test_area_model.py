"""Area models: angle referencing, the plant-state map, and the prediction error against the plant."""
import numpy as np
import pytest

from area_controller.area_model import build_model
from area_controller.areas import central_area, load_areas
from area_controller.equivalent import build_reduced_case
from plant.scenario import load_scenario
from plant.simulator import Simulator


@pytest.fixture(scope="module")
def models(ps70):
    ar = load_areas("paper70-2areas", ps70)
    out = {"central": build_model(ps70, central_area(ps70), ps70)}
    for a in ar.areas:
        ac = build_reduced_case(ps70, ar, a.name)
        out[a.name] = build_model(ac.ps, a, ps70, ac)
    return out


def test_no_zero_angle_mode_and_drift_invariance(ps70, models):
    m = models["central"]
    assert np.max(np.linalg.eigvals(m.A).real) < -1e-6        # the angle-reference zero is gone
    # a uniform rotation of every machine angle is not a state deviation
    x = ps70.x0.copy()
    for g in ps70.gen_numbers:
        x[ps70.index(f"G{g}.delta")] += 0.3
    for mm in models.values():
        assert np.max(np.abs(mm.state_from_plant(x, ps70.x0))) < 1e-12


def test_prediction_error(ps70, models):
    """1.5 s open-loop speed predictions from plant states after the bus-1 fault."""
    rec = Simulator(ps70, load_scenario("fault-bus1"), step=0.005).run(8.0)
    om = rec.omega()
    limits = {"central": 0.05, "A1": 0.35, "A2": 0.5}
    for name, m in models.items():
        gi = [ps70.gen_idx[int(s.split("_G")[1])] for s in m.speed_names]
        rel = []
        for tk in np.arange(0.2, 6.0, 0.5):
            k0 = int(np.argmin(np.abs(rec.t - tk)))
            x = m.state_from_plant(rec.x[k0], ps70.x0)
            err, ref = [], []
            for i in range(15):
                x = m.Ad @ x
                k = int(np.argmin(np.abs(rec.t - (tk + 0.1 * (i + 1)))))
                err.append(m.Cy @ x - (om[k, gi] - 1))
                ref.append(om[k, gi] - 1)
            rel.append(np.sqrt(np.mean(np.square(err))) / np.sqrt(np.mean(np.square(ref))))
        assert np.mean(rel) < limits[name], (name, np.mean(rel))
