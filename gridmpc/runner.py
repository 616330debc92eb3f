"""The closed loop in one process: plant simulator + the controllers of a scheme, every 0.1 s.

This is the fast path for studies and the reference the distributed runtime must reproduce: the
processes of ``gridmpc launch`` call the same objects in the same order.

Per control instant t_k = k dt: the plant is advanced to t_k with the inputs held (zero-order hold);
each controller reads its measurements at t_k (the ideal estimator's plant states, its units' speeds,
its tie-line powers), solves its QP and its first move is applied from t_k on.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from area_controller.build import ControllerBundle, build_controllers
from area_controller.estimators import BoundaryEstimator
from area_controller.schemes import MPCSettings
from plant.scenario import Scenario
from plant.simulator import Recorder, Simulator
from plant.system import PowerSystem

from .metrics import dominant_damping, j_omega, j_tie

log = logging.getLogger(__name__)


@dataclass
class RunResult:
    scheme: str
    ps: PowerSystem
    sim: Simulator
    rec: Recorder
    bundles: list[ControllerBundle]
    wall_s: float
    summary: dict = field(default_factory=dict)


def measurements(ps: PowerSystem, sim: Simulator, b: ControllerBundle, need_ties: bool, ev=None):
    """What controller b receives at the current instant: estimator data, speed deviations, tie powers."""
    x = sim.x
    data = b.estimator.select(x)
    y = ps.view(x, "mac")[1, b.gen_index] - 1.0
    p = None
    if need_ties:
        ev = ev if ev is not None else sim.evaluate_now()
        Vnode = sim.net.bus_voltages(ev.psi, ev.Vn)
        S = ps.network.line_flows(sim.net, Vnode, b.tie_rows, b.tie_from)
        p = S.real - b.model.p0
    return data, y, p


PMU_INTERVAL = 0.02  # s: reporting interval of the PMUs the boundary estimator differentiates


def tie_phasors(ps, sim, b: ControllerBundle, t: float, V_now: np.ndarray):
    """Voltage at the area end of each tie and the power entering it there at time t (what the
    area's own PMUs report): now, or the recorded sample nearest to an earlier t."""
    rec = sim.rec
    if abs(t - sim.t) < 1e-9 or rec.n == 0:
        V = V_now
    else:
        V = rec.V[int(np.argmin(np.abs(rec.t - t)))]
    net = ps.network
    rows = b.tie_rows
    f, tt = net.lf[rows], net.lt[rows]
    S = net.line_flows(sim.net, V, rows, b.tie_from)
    Va = np.where(b.tie_from, V[f], V[tt])
    return Va, S


def control_step(ps, sim, bundles, t: float, u: np.ndarray) -> np.ndarray:
    """Every controller's move at time t, written into the plant input vector u (returned)."""
    ev = None
    V_now = None
    for b in bundles:
        boundary = isinstance(b.estimator, BoundaryEstimator)
        need = b.mpc.use_ties
        if (need or boundary) and ev is None:
            ev = sim.evaluate_now()
            V_now = sim.net.bus_voltages(ev.psi, ev.Vn)
        data, y, p = measurements(ps, sim, b, need, ev)
        if boundary:
            Va, Sa = tie_phasors(ps, sim, b, t, V_now)
            Vp, Sp = tie_phasors(ps, sim, b, t - PMU_INTERVAL, V_now)
            xhat = b.estimator.estimate(t, data, Va, Sa, Vp, Sp, PMU_INTERVAL, b.mpc.predicted_state())
        else:
            xhat = b.estimator.estimate(t, data)
        info = b.mpc.step(xhat, y, p)
        u[b.u_index] = info.u
    return u


def run_closed_loop(ps: PowerSystem, scenario: Scenario, scheme: str, duration: float | None = None,
                    areas="paper70-2areas", settings: MPCSettings | None = None, step: float = 0.005,
                    equivalent: str = "aggregate", estimator: str = "boundary",
                    bundles: list[ControllerBundle] | None = None, progress=None) -> RunResult:
    """Run ``scheme`` on ``scenario`` for ``duration`` s; returns the recorder and the controllers."""
    settings = (settings or MPCSettings()).validate()
    T = scenario.duration if duration is None else float(duration)
    if bundles is None:
        bundles = build_controllers(ps, scheme, areas, settings, equivalent=equivalent, estimator=estimator)
    for b in bundles:
        b.mpc.reset()
    sim = Simulator(ps, scenario, step=step)
    u = np.zeros(ps.n_inputs)
    n = int(round(T / settings.dt))
    w0 = time.perf_counter()
    for k in range(n):
        t = k * settings.dt
        sim.advance(t)
        if bundles:
            sim.set_inputs(control_step(ps, sim, bundles, t, u))
        if progress is not None:
            progress(k + 1, n)
    sim.advance(T)
    sim.finish()
    wall = time.perf_counter() - w0
    res = RunResult(scheme=scheme, ps=ps, sim=sim, rec=sim.rec, bundles=bundles, wall_s=wall)
    res.summary = summarize(res, scenario, settings)
    return res


def clearing_time(sim: Simulator) -> float:
    """End of the disturbance: the last event applied (0 if none)."""
    return max((t for t, _ in sim.applied), default=0.0)


def summarize(res: RunResult, scenario: Scenario, settings: MPCSettings) -> dict:
    rec = res.rec
    t0 = clearing_time(res.sim)
    p12 = rec.line("1-2").real
    zeta, f = dominant_damping(rec.t, p12, t0 + 0.5)
    times = np.concatenate([np.asarray(b.mpc.solve_times) for b in res.bundles]) if res.bundles else np.zeros(0)
    fails = sum(b.mpc.stats["failures"] + b.mpc.stats["late"] + b.mpc.stats["nonfinite"] for b in res.bundles)
    u_all = rec.u
    return {
        "case": res.ps.case.name, "scenario": scenario.name, "scheme": res.scheme,
        "duration_s": float(rec.t[-1]), "clearing_time_s": t0,
        "J_omega": j_omega(rec.t, rec.omega(), t0), "J_tie": j_tie(rec.t, p12, t0),
        "damping_tie": zeta, "freq_tie_Hz": f,
        "u_max_abs": float(np.max(np.abs(u_all))) if u_all.size else 0.0,
        "qp_ms_median": float(np.median(times) * 1e3) if times.size else None,
        "qp_ms_p99": float(np.percentile(times, 99) * 1e3) if times.size else None,
        "qp_solves": int(sum(b.mpc.stats["solves"] for b in res.bundles)),
        "qp_failures": int(fails),
        "controllers": {b.name: {"inputs": b.model.input_names, "states": b.model.n, **b.mpc.stats}
                        for b in res.bundles},
        "settings": {"dt": settings.dt, "Hp": settings.Hp, "Hu": settings.Hu, "u_max": settings.u_max,
                     "r_tie": settings.r_tie, "feedback": settings.feedback,
                     "discretization": settings.discretization, "plant_step_s": res.sim.h},
        "wall_time_s": res.wall_s,
        "events": [{"t": t, "event": d} for t, d in res.sim.applied],
    }
