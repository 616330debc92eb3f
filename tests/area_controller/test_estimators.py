"""Boundary-PMU estimator of the neighbours' equivalents: exact at the operating point, equivariant
under a rotation of the whole system, speeds from two readings, bad data and missing readings."""
import numpy as np
import pytest

from gridmpc.control import ControllerRuntime


@pytest.fixture(scope="module")
def area(ps70):
    from area_controller.build import build_controllers
    from area_controller.schemes import MPCSettings
    from gridmpc.driver import ControllerPort, PlantDriver
    from plant.scenario import load_scenario

    st = MPCSettings().validate()
    bundles = build_controllers(ps70, "implicit", "paper70-2areas", st)
    specs = [ControllerPort.from_bundle(ps70, b, st.u_max) for b in bundles]
    d = PlantDriver(ps70, load_scenario("flat"), specs)
    d.advance(0.0)
    b = [x for x in bundles if x.name == "A2"][0]
    rt = ControllerRuntime(b)
    Va, Sa = rt.tie_phasors(d.readings_at(0.0), 0.0)
    return b, Va, Sa


def fresh(b):
    from area_controller.estimators import BoundaryEstimator

    e = b.estimator
    e2 = BoundaryEstimator.__new__(BoundaryEstimator)
    e2.__dict__.update(e.__dict__)
    e2._phi = np.zeros_like(e._phi)
    e2._w = np.zeros_like(e._w)
    e2._Vb_last = None
    e2.degraded = e2.bad_data = 0
    return e2


def test_exact_at_the_operating_point(area):
    b, Va, Sa = area
    e = fresh(b)
    phi = e.angles(Va, Sa)
    assert e.complete and np.max(np.abs(phi)) < 1e-8 and np.max(e.residual) < 1e-8


@pytest.mark.parametrize("delta", [0.01, -0.05, 0.2])
def test_a_rotation_of_the_whole_system_is_seen_as_that_angle(area, delta):
    b, Va, Sa = area
    e = fresh(b)
    phi = e.angles(Va * np.exp(1j * delta), Sa)       # powers do not change under a rotation
    np.testing.assert_allclose(phi, delta, atol=1e-9)


def test_speed_from_two_readings_tau_apart(area):
    b, Va, Sa = area
    e = fresh(b)
    tau, w = 0.02, 1e-3                                # 1 mHz pu: the equivalent turns w * omega_b rad/s
    d = w * e.omega_b * tau
    own = e.x0.copy()
    x = e.estimate(0.02, own, Va * np.exp(1j * d), Sa, Va, Sa, tau)
    full = e.E @ x if x.shape[0] != e.E.shape[0] else x
    np.testing.assert_allclose(full[e.i_omega], w, rtol=1e-6)


def test_inconsistent_reading_is_dropped_as_bad_data(area):
    b, Va, Sa = area
    e = fresh(b)
    e.angles(Va, Sa)                                   # a complete reading to fill from
    bad = Va.copy()
    bad[0] *= 1.05                                     # a 5 % error on one tie-end voltage
    phi = e.angles(bad, Sa)
    assert e.bad_data == 1 and not e.complete
    assert np.max(np.abs(phi)) < 1e-3                  # the rest still says: nothing moved
    e2 = fresh(b)
    e2.bad_data_residual = np.inf                      # without the test the bias goes into the angle
    assert np.max(np.abs(e2.angles(bad, Sa))) > 10 * np.max(np.abs(phi))


def test_missing_reading_without_history_gives_nothing_then_fills(area):
    b, Va, Sa = area
    e = fresh(b)
    miss = Va.copy()
    miss[1] = np.nan
    assert e.angles(miss, Sa) is None                  # nothing to fill the unread bus from
    e.angles(Va, Sa)
    phi = e.angles(miss, Sa)
    assert phi is not None and not e.complete and np.max(np.abs(phi)) < 1e-8


@pytest.mark.slow
def test_pmu_noise_does_not_destroy_the_distributed_control(ps70):
    """0.5 % RMS TVE on every PMU: the equivalents' speeds come from the observer (model prediction
    + angle innovation over the control period), not from 20 ms angle differences, which divided
    the noise by omega_b * 20 ms and made coord2 four times worse than the PSSs alone."""
    from gridmpc.runner import run_closed_loop
    from plant.scenario import load_scenario

    sc = load_scenario("fault-bus1")
    none = run_closed_loop(ps70, sc, "none", 20.0).summary["J_omega"]
    clean = run_closed_loop(ps70, sc, "coord2", 20.0).summary["J_omega"]
    noisy = run_closed_loop(ps70, sc, "coord2", 20.0, pmu_noise=0.005).summary["J_omega"]
    assert noisy < 1.3 * clean and noisy < 0.5 * none


@pytest.mark.parametrize("cfg, area", [("paper70-5areas", "NETS"), ("paper70-2areas-coherent4", "A2")])
def test_boundary_estimator_refuses_what_the_boundary_cannot_observe(ps70, cfg, area):
    """Several equivalents behind few boundary buses: the fit's Jacobian is near singular (its
    singular values spread over 1e3), the angle estimates would be noise (the MPCs then collapse the
    grid on the paper's fault), so the boundary estimator refuses with the way out; 'coi' builds."""
    from area_controller.build import build_controllers
    from area_controller.schemes import MPCSettings
    from plant.errors import SettingsError

    with pytest.raises(SettingsError, match=rf"area {area}: its \d boundary buses do not observe .* use the 'coi' estimator"):
        build_controllers(ps70, "implicit", cfg, MPCSettings())
    assert build_controllers(ps70, "implicit", cfg, MPCSettings(), estimator="coi")
    two = build_controllers(ps70, "implicit", "paper70-2areas", MPCSettings())
    assert [b.estimator.observability for b in two] == [pytest.approx(1.0), pytest.approx(1.0)]
