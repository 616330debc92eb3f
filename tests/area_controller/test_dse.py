"""Dynamic state estimation from PMUs (area_controller.dse): against the simulator's states (the
ground truth), against filterpy's UKF (an implementation nobody here wrote), and its rules for
missing, unusable and returning frames."""
import numpy as np
import pytest

from area_controller.dse import AreaDSE, DSESettings, UnitModel, take
from area_controller.ukf import SRUKF, SigmaWeights


def _run(ps, scenario, T, noise=0.0, drop=None, seed=1):
    """Open loop (PSSs only) with every area's PMUs: per reporting instant, A2's unit frames as
    arrays (V, S, ok, freq), the plant's machine states, field voltages and mechanical powers."""
    from area_controller.areas import load_areas
    from gridmpc.driver import ControllerPort, PlantDriver
    from plant.scenario import load_scenario

    areas = load_areas("paper70-2areas", ps)
    a = areas["A2"]
    specs = [ControllerPort(name=x.name, input_index=np.array([ps.input_index[n] for n in x.inputs]), input_names=x.inputs,
                      state_cols=np.zeros(0, int), state_names=[],
                      gen_index=np.array([ps.gen_idx[g] for g in x.generators]), pmus=list(x.pmus), u_max=0.1)
             for x in areas.areas]
    d = PlantDriver(ps, load_scenario(scenario), specs, pmu_noise=noise, seed=seed)
    gi = np.array([ps.gen_idx[g] for g in a.generators])
    out = []
    for k in range(int(round(T * 60)) + 1):
        t = k / 60
        d.advance(t)
        fr = d.readings_at(t)
        V = np.zeros(len(gi), complex)
        S = np.zeros(len(gi), complex)
        ok = np.zeros(len(gi), bool)
        fq = np.full(len(gi), 60.0)
        for i, g in enumerate(a.generators):
            f = fr.get(f"G{g}")
            if f is not None and not (drop and drop[0] == g and drop[1] <= t < drop[2]):
                V[i], S[i], ok[i], fq[i] = f.vm * np.exp(1j * f.va), complex(f.gen_p, f.gen_q), True, f.freq
        x = d.sim.x.copy()
        _dx, ev = ps.evaluate(x.copy(), d.u, d.sim.net, d.sim.Vn)
        out.append((t, V, S, ok, fq, ps.view(x, "mac")[:, gi].copy(), ev.vex[gi].copy(), ev.pm[gi].copy(), x))
    return a, gi, out


def _feed(dse, frames):
    for t, V, S, ok, fq, *_ in frames:
        dse.step(t, V, S, ok, fq, np.zeros(len(dse.inputs)))


def _rms(dse, frames, gi, ps, t0):
    from area_controller.areas import inertia
    from gridmpc.metrics import estimation_errors

    h = dse.history
    return estimation_errors([x[0] for x in h], np.array([x[1] for x in h]), np.array([x[2] for x in h]),
                             [f[0] for f in frames], np.array([f[5][0] for f in frames]),
                             np.array([f[5][1] for f in frames]), inertia(ps)[gi], t0)


@pytest.fixture(scope="module")
def fault_frames(ps70):
    return _run(ps70, "fault-bus1", 3.0)


@pytest.fixture(scope="module")
def ps70_g9():
    """paper70 with data16m's own PSS on G9 (K = 100, lead-lag 0.2 / 0.1 s twice, output +0.2 / -0.05
    pu: plant/cases/paper70.md, "N-1 robustness"): on its KA = 200 static exciter without TA the
    field voltage moves by 8e4 pu per pu of speed within a step."""
    from plant.case import load_case
    from plant.system import PowerSystem

    c = load_case("paper70")
    t = c.tables["pss"]
    t[[i for i in range(len(t)) if int(t[i, 1]) == 9][0], 2:] = [100, 10, 0.2, 0.1, 0.2, 0.1, 0.2, -0.05]
    return PowerSystem(c)


@pytest.mark.parametrize("case", ["ps70", "ps70_g9"])
def test_steady_state_is_reproduced(case, request):
    """At the operating point (flat scenario, exact PMUs) the estimate is the plant's initial state,
    every state the estimator holds (machines, exciters, PSSs, governors), to the sigma-point bias
    its initial uncertainty leaves after 1 s (below 1e-4 pu and 1e-4 rad on the machines), on the
    shipped case and with data16m's PSS on G9 alike, and no frame rejected."""
    ps = request.getfixturevalue(case)
    a, gi, frames = _run(ps, "flat", 1.0)
    dse = AreaDSE(ps, a.generators, a.inputs)
    _feed(dse, frames)
    x0 = np.array([ps.x0[ps.index(n)] for n in dse.names])
    err = np.abs(dse.vector() - x0)
    m = np.zeros(len(err), bool)
    m[: 6 * dse.nu] = True                          # the machine states come first
    assert err[m].max() < 1e-4, dse.names[int(np.argmax(np.where(m, err, 0)))]
    # the controls see the filter's speed: the governors' gain (rating / 5 % droop, hundreds of pu on
    # the machine base) turns its 1e-6 bias into a few 1e-4 of power order
    assert err.max() < 1e-3, dse.names[int(np.argmax(err))]
    assert dse.observable.all() and dse.stats["rejected"] == 0


def test_g9_lost_without_the_point_field(ps70_g9):
    """The cause of G9's loss with data16m's PSS: with every sigma point given the mean's field
    voltage (``field="mean"``) the filter does not know that its speed error reaches E_fd times 8e4,
    and at the operating point with exact PMUs it rejects G9's frames and re-initialises it over and
    over (measured: 40 rejections, 5 re-initialisations in 1 s); with the point field none."""
    a, gi, frames = _run(ps70_g9, "flat", 1.0)
    dse = AreaDSE(ps70_g9, a.generators, a.inputs, settings=DSESettings(field="mean"))
    _feed(dse, frames)
    assert dse.stats["rejected"] > 10 and dse.stats["reinit"] >= 2


def _rms_units(dse, frames, gi, ps, t0, k):
    from area_controller.areas import inertia
    from gridmpc.metrics import estimation_errors

    h = dse.history
    return estimation_errors([x[0] for x in h], np.array([x[1][k] for x in h]), np.array([x[2][k] for x in h]),
                             [f[0] for f in frames], np.array([f[5][0][k] for f in frames]),
                             np.array([f[5][1][k] for f in frames]), inertia(ps)[gi[k]], t0)


@pytest.mark.parametrize("case", ["ps70", "ps70_g9"])
def test_fault_tracked_without_noise(case, request):
    """The bus-1 fault with exact PMUs: after 0.2 s from the clearing the angles (relative to the
    area's centre of inertia) and speeds follow the simulator's: G1-G8 within 0.05 deg and 5e-6 pu
    (measured 0.005 deg, 6e-7 pu), G9 within 0.05 deg and 1e-5 pu on the shipped case and with
    data16m's PSS (measured 0.008 deg, 5.6e-6 pu there; before the point field 0.7 deg, 2.5e-4 pu,
    unobservable most of the run), no frame rejected."""
    ps = request.getfixturevalue(case)
    a, gi, frames = _run(ps, "fault-bus1", 3.0)
    dse = AreaDSE(ps, a.generators, a.inputs)
    _feed(dse, frames)
    e = _rms(dse, frames, gi, ps, 0.35)
    assert e["samples"] > 150
    assert dse.ukf.repairs == 0 and dse.stats["rejected"] == 0
    k8 = [i for i, g in enumerate(a.generators) if g != 9]
    e8 = _rms_units(dse, frames, gi, ps, 0.35, k8)
    assert e8["angle_rmse_deg"] < 0.05 and e8["speed_rmse_pu"] < 5e-6, e8
    # G9 alone: its angle relative to the area's centre of inertia from the estimates of all units
    i9 = a.generators.index(9)
    from area_controller.areas import inertia

    M = inertia(ps)[gi]
    h = dse.history
    th = np.array([x[0] for x in h])
    tt = np.array([f[0] for f in frames])
    sel = th >= 0.35
    kk = np.searchsorted(tt, th[sel] - 1e-9)
    d_est = np.array([x[1] for x in h])[sel]
    d_tru = np.array([frames[j][5][0] for j in kk])
    rel = lambda d: d[:, i9] - d @ M / M.sum()  # noqa: E731
    ang = np.degrees(np.sqrt(np.mean((rel(d_est) - rel(d_tru)) ** 2)))
    spd = np.sqrt(np.mean((np.array([x[2][i9] for x in h])[sel] - np.array([frames[j][5][1][i9] for j in kk])) ** 2))
    assert ang < 0.05 and spd < 1e-5, (ang, spd)


def test_silent_unit_unobservable_then_reinitialised(ps70, fault_frames):
    """G5's frames missing for 0.5 s: prediction only, unobservable after 0.25 s (the controller's
    degradation rules take over), re-initialised by its next frame (measured: once more 0.3 s later,
    mid-swing), observable again after the settling frames, and tracking again 1.5 s later (speed
    within a tenth of the swing)."""
    a, gi, _ = fault_frames
    a, gi, frames = _run(ps70, "fault-bus1", 3.0, drop=(5, 1.0, 1.5))
    dse = AreaDSE(ps70, a.generators, a.inputs)
    seen = {}
    for t, V, S, ok, fq, *_ in frames:
        dse.step(t, V, S, ok, fq, np.zeros(len(dse.inputs)))
        seen[round(t, 3)] = dse.unobservable()
    assert seen[1.1] == [] and seen[1.3] == ["G5"] and seen[1.483] == ["G5"]
    assert seen[1.5] == ["G5"]                                # settling frames after the re-init
    assert all(seen[round(k / 60, 3)] == [] for k in range(130, 181))   # observable from 2.17 s on
    i = a.generators.index(5)
    tail = frames[-1]
    assert abs(dse.ukf.x[i, 1] - tail[5][1, i]) < 1e-4      # swings of 1e-3 pu
    assert dse.stats["skipped"] >= 29


def test_settings_are_checked(ps70):
    with pytest.raises(ValueError, match="noise_tve"):
        AreaDSE(ps70, [1], ["exc_G1"], settings=DSESettings(noise_tve=-1.0))
    with pytest.raises(ValueError, match="field must be one of"):
        AreaDSE(ps70, [1], ["exc_G1"], settings=DSESettings(field="median"))
    with pytest.raises(ValueError, match="mode"):
        UnitModel(ps70.mac, ps70.sat_on, 1, mode="power")


def test_matches_filterpy_on_one_generator(ps70):
    """filterpy's UKF (2.0-era API, van der Merwe sigma points, scipy's Cholesky) and this
    square-root UKF on G1: same machine model, inputs, noise covariances, sigma-point parameters and
    noisy PMU data; the estimates agree to 1e-6 at every instant. One difference of method is aligned
    explicitly: filterpy's update reuses the propagated sigma points (whose spread lacks Q), this
    filter redraws them from the predicted mean and covariance, so filterpy's are redrawn too."""
    pytest.importorskip("filterpy", reason="filterpy (PyPI, the 'test' extra) is the independent UKF")
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    a, gi, frames = _run(ps70, "fault-bus1", 0.6, noise=0.005)
    p1 = take(ps70.mac, gi[:1])
    sat = ps70.sat_on[gi[:1]]
    m13 = UnitModel(p1, sat, 13, "current")
    m1 = UnitModel(p1, sat, 1, "current")
    dt = 1 / 60
    Q = np.diag([1e-8, 1e-9, 1e-6, 1e-6, 1e-6, 1e-6]) * dt
    R = np.eye(2) * 1e-4
    x0 = frames[0][5][:, 0].copy()
    P0 = np.diag([0.005, 2e-4, 0.005, 0.005, 0.005, 0.005]) ** 2
    mine = SRUKF(6, 2, 1, SigmaWeights(6, 1.0, 2.0, 0.0))
    mine.set(x0[None], np.linalg.cholesky(P0)[None])

    def fx(x, dt, W, vex, pm):
        return m1.propagate(x[None, None, :], W, vex, vex, pm, pm, dt / 2)[0, 0]

    def hx(x, W1):
        return m1.measure(x[None, None, :], W1)[0, 0]

    fp = UnscentedKalmanFilter(dim_x=6, dim_z=2, dt=dt, fx=fx, hx=hx,
                               points=MerweScaledSigmaPoints(6, alpha=1.0, beta=2.0, kappa=0.0))
    fp.x, fp.P, fp.Q, fp.R = x0.copy(), P0.copy(), Q, R
    W_prev = np.conj(frames[0][2][:1] / frames[0][1][:1])
    worst = 0.0
    for k in range(1, len(frames)):
        t, V, S, ok, fq, _xm, vex, pm, _x = frames[k]
        W1 = np.conj(S[:1] / V[:1])
        W = np.vstack([W_prev, 0.5 * (W_prev + W1), W1])      # two sub-steps of dt / 2
        vx = np.tile(frames[k - 1][6][:1], (2, 1))
        pmx = np.tile(frames[k - 1][7][:1], (2, 1))
        mine.predict(lambda X: m13.propagate(X, W, vx, vx, pmx, pmx, dt / 2), np.linalg.cholesky(Q)[None])
        inn = mine.innovation(lambda Y: m13.measure(Y, W1), np.linalg.cholesky(R)[None],
                              np.array([[V[0].real, V[0].imag]]))
        mine.correct(inn, np.array([0]))
        fp.predict(W=W, vex=vx, pm=pmx)
        fp.sigmas_f = fp.points_fn.sigma_points(fp.x, fp.P)
        fp.update(np.array([V[0].real, V[0].imag]), W1=W1)
        worst = max(worst, float(np.max(np.abs(mine.x[0] - fp.x))))
        np.testing.assert_allclose(mine.P[0], fp.P, atol=1e-9)
        W_prev = W1
    assert worst < 1e-6, worst
