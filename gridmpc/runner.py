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
from area_controller.schemes import MPCSettings
from plant.scenario import Scenario
from plant.simulator import Recorder, Simulator
from plant.system import PowerSystem

from .control import ControllerRuntime, MissingMeasurement
from .driver import AreaSpec, PlantDriver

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


def specs_for(ps: PowerSystem, bundles: list[ControllerBundle], settings: MPCSettings) -> list[AreaSpec]:
    return [AreaSpec.from_bundle(ps, b, settings.u_max) for b in bundles]


def run_closed_loop(ps: PowerSystem, scenario: Scenario, scheme: str, duration: float | None = None,
                    areas="paper70-2areas", settings: MPCSettings | None = None, step: float = 0.005,
                    equivalent: str = "aggregate", estimator: str = "boundary",
                    bundles: list[ControllerBundle] | None = None, progress=None, pmu_rate: float = 50.0,
                    seed: int = 1, delay: float = 0.0, pmu_noise: float = 0.0,
                    update_models: bool = True) -> RunResult:
    """Run ``scheme`` on ``scenario`` for ``duration`` s; returns the recorder and the controllers.

    ``delay``: a fixed dead time [s] between a measurement and the application of the command
    computed from it (the MPC settings' ``delay`` should then be set to match). ``pmu_noise``: RMS
    total vector error of every PMU (see :class:`wams.pmu.PMU`). ``update_models``: when a line
    trip (or reclosure) has changed the grid, the controllers are rebuilt at the next control
    instant for the new topology (:func:`rebuild_for_topology`); False keeps the models of the
    initial grid (the paper's setting)."""
    settings = (settings or MPCSettings()).validate()
    T = scenario.duration if duration is None else float(duration)
    if bundles is None:
        bundles = build_controllers(ps, scheme, areas, settings, equivalent=equivalent, estimator=estimator)
    for b in bundles:
        b.mpc.reset()
    driver = PlantDriver(ps, scenario, specs_for(ps, bundles, settings), step=step, pmu_rate=pmu_rate, seed=seed,
                         pmu_noise=pmu_noise)
    _inject_grid_faults(driver.sim, scenario)
    runtimes = [ControllerRuntime(b) for b in bundles]
    sim = driver.sim
    n = int(round(T / settings.dt))
    topo_seen = sim.topo
    model_lines = _lines_out(sim.topo)     # the lines out of service the models are built for
    model_updates = []
    w0 = time.perf_counter()
    for k in range(n):
        t = k * settings.dt
        driver.advance(t)
        if update_models and bundles and sim.topo != topo_seen:
            topo_seen = topo = sim.topo
            # a fault is a transient: the models wait for the grid it leaves (the same one, mostly)
            if not (topo.faults or topo.stub_faults) and (_lines_out(topo) != model_lines or topo.gens_out
                                                           or topo.load_delta):
                new, note = rebuild_for_topology(ps, topo, bundles, scheme, areas, settings, equivalent, estimator)
                model_updates.append({"t": t, "note": note, "rebuilt": new is not None})
                if new is not None:
                    bundles = new
                    runtimes = [ControllerRuntime(b) for b in bundles]
                    model_lines = _lines_out(topo)
        for rt in runtimes:
            x, y = driver.area_state(rt.name)
            now = driver.readings_at(t) if rt.needs_frames else None
            prev = driver.readings_at(max(t - rt.tau, 0.0)) if rt.needs_frames else None
            try:
                info = rt.step(t, x, y, now, prev)
                u = info.u
            except MissingMeasurement as exc:
                log.warning("%s: %s; zero input", rt.name, exc)
                u = np.zeros(len(rt.b.u_index))
            driver.schedule(rt.name, t + delay, u)
        if progress is not None:
            progress(k + 1, n)
    driver.advance(T)
    sim.finish()
    wall = time.perf_counter() - w0
    res = RunResult(scheme=scheme, ps=ps, sim=sim, rec=sim.rec, bundles=bundles, wall_s=wall)
    res.summary = summarize(res, scenario, settings)
    res.summary["model_updates"] = model_updates
    return res


def _lines_out(topo) -> frozenset:
    """Line rows a topology takes out of service (both ends, or one end open)."""
    return frozenset(topo.lines_out) | frozenset(r for r, _end in topo.open_ends)


def rebuild_for_topology(ps: PowerSystem, topo, bundles: list[ControllerBundle], scheme: str, areas,
                         settings: MPCSettings, equivalent: str = "aggregate", estimator: str = "boundary"):
    """Controllers of ``scheme`` rebuilt for the grid after the switching ``topo`` (its lines out of
    service, linearized at the new topology's power flow: :meth:`PowerSystem.after`). Returns
    (bundles, note); bundles is None, with the reason in the note, when there is nothing to rebuild
    for (a fault still on, tripped machines, load steps, an island) or the new controllers would not
    fit the plant's view of the old ones (other inputs or states): the old ones then go on."""
    ps_new = ps.after(topo)
    if topo.faults or topo.stub_faults:
        return None, "fault on: models kept"
    if ps_new is None:
        return None, "no steady state for this topology (machines out, load steps or an island): models kept"
    lines = ps_new.case.name.split(" without ")[-1] if ps_new is not ps else "none"
    try:
        new = build_controllers(ps_new, scheme, areas if isinstance(areas, str) or areas is None else areas.name,
                                settings, equivalent=equivalent, estimator=estimator)
    except Exception as exc:  # noqa: BLE001 - any failure keeps the running controllers
        return None, f"rebuild for lines out {lines} failed ({exc}): models kept"
    for old, b in zip(bundles, new):
        if (old.name != b.name or list(old.model.input_names) != list(b.model.input_names)
                or not np.array_equal(np.asarray(old.estimator.cols), np.asarray(b.estimator.cols))):
            return None, f"rebuilt {b.name} does not match the running one: models kept"
    log.info("controllers rebuilt for the grid with lines out: %s", lines)
    return new, f"models rebuilt for lines out: {lines}"


def _inject_grid_faults(sim: Simulator, scenario: Scenario) -> None:
    """Grid faults of the scenario's ``[[inject]]`` schedule become plant events; the other kinds
    need the distributed runtime (``gridmpc launch``) and are skipped with a warning."""
    if not scenario.inject:
        return
    from .faults import grid_events, schedule_from

    skipped = []
    for spec in schedule_from(scenario.inject, f"{scenario.name} inject"):
        if spec.owner == "plant":
            for ev in grid_events(spec, spec.t or 0.0):
                sim.add_event(ev)
        else:
            skipped.append(spec.kind)
    if skipped:
        log.warning("in-process run: %d injected faults (%s) need gridmpc launch and are skipped",
                    len(skipped), ", ".join(sorted(set(skipped))))


def clearing_time(scenario: Scenario) -> float:
    """End of the scenario's disturbance: its last event (0 if none); injected faults do not move it."""
    return max((e.t for e in scenario.events), default=0.0)


def summarize(res: RunResult, scenario: Scenario, settings: MPCSettings) -> dict:
    rec = res.rec
    t0 = clearing_time(scenario)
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
                     "offset_decay": settings.offset_decay,
                     "discretization": settings.discretization, "plant_step_s": res.sim.h},
        "wall_time_s": res.wall_s,
        "events": [{"t": t, "event": d} for t, d in res.sim.applied],
    }
