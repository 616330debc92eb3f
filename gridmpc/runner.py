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
from plant.checks import check_duration
from plant.errors import RunStopped
from plant.scenario import Scenario
from plant.simulator import Recorder, Simulator
from plant.system import PowerSystem

from .control import (PMU_RATE, ControllerRuntime, MissingMeasurement, gen_trip_note, no_model_note,
                      rebuild_for_lines)
from .driver import ControllerPort, PlantDriver

from .measured_modes import measured_modes
from .metrics import j_omega, j_osc, j_tie, tie_column
from .runtime.runconfig import check_pmu_rate
from .stops import stop_record
from .metrics import estimate_table, estimation_entry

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
    cpu_s: float = 0.0        # CPU time of this process in the loop (wall_s's span) [s]
    truth: list = field(default_factory=list)     # (t, angles, speeds) of every machine at each PMU reading
    stopped: RunStopped | None = None             # what ended the run before its end time (on_stop="record")


def specs_for(ps: PowerSystem, bundles: list[ControllerBundle], settings: MPCSettings) -> list[ControllerPort]:
    return [ControllerPort.from_bundle(ps, b, settings.u_max) for b in bundles]


def run_closed_loop(ps: PowerSystem, scenario: Scenario, scheme: str, duration: float | None = None,
                    areas="paper70-2areas", settings: MPCSettings | None = None, step: float = 0.005,
                    equivalent: str = "aggregate", estimator: str = "boundary",
                    bundles: list[ControllerBundle] | None = None, progress=None, pmu_rate: float = PMU_RATE,
                    seed: int = 1, delay: float = 0.0, pmu_noise: float = 0.0,
                    update_models: bool = True, after_gen_trip: str = "stop", state: str = "ideal",
                    on_stop: str = "raise") -> RunResult:
    """Run ``scheme`` on ``scenario`` for ``duration`` s; returns the recorder and the controllers.

    ``delay``: a fixed dead time [s] between a measurement and the application of the command
    computed from it (the MPC settings' ``delay`` should then be set to match). ``pmu_noise``: RMS
    total vector error of every PMU (see :class:`wams.pmu.PMU`). ``update_models``: when a line
    trip (or reclosure) has changed the grid, the controllers are rebuilt at the next control
    instant for the new topology (:func:`gridmpc.control.rebuild_for_lines`); False keeps the models of the
    initial grid (the paper's setting). ``after_gen_trip``: "stop" (the controllers stop once a
    generator trips, the PSSs go on alone) or "keep" (see :func:`gridmpc.control.gen_trip_note`).
    ``state``: "pmu" (each controller estimates its own area's state from its PMUs, assuming their
    noise is ``pmu_noise``: ``area_controller.dse``) or "ideal" (the plant's exact states: a
    benchmark, not deployable). ``on_stop``: when the plant stops the run before ``duration``
    (:class:`plant.errors.RunStopped`: a loss of synchronism, an island that cannot be simulated, a
    failed network solution), "raise" it, or "record" it: the result then holds the run up to the
    stop, its summary says why and when (``stopped``, :func:`gridmpc.stops.stop_record`)."""
    if on_stop not in ("raise", "record"):
        raise ValueError(f"on_stop must be 'raise' or 'record', got {on_stop!r}")
    settings = (settings or MPCSettings()).validate()
    check_pmu_rate(pmu_rate, settings.dt)
    T = scenario.duration if duration is None else check_duration(duration)
    if bundles is None:
        bundles = build_controllers(ps, scheme, areas, settings, equivalent=equivalent, estimator=estimator,
                                    state=state, pmu_noise=pmu_noise)
    for b in bundles:
        b.mpc.reset()
    driver = PlantDriver(ps, scenario, specs_for(ps, bundles, settings), step=step, pmu_rate=pmu_rate, seed=seed,
                         pmu_noise=pmu_noise)
    tamper = _inject_grid_faults(driver.sim, scenario)
    tampering = _Tampering(tamper) if tamper is not None else None
    tau = 1.0 / pmu_rate
    runtimes = [ControllerRuntime(b, tau=tau) for b in bundles]
    sim = driver.sim
    n = int(round(T / settings.dt))
    model_lines = driver.model_lines_out()     # the lines out of service the models are built for
    gen_trip_note(frozenset(), after_gen_trip)   # checks the policy
    stopped = None                             # why the controllers stopped (a generator trip)
    model_updates = []
    w0, c0 = time.perf_counter(), time.process_time()
    stop = None
    try:
        for k in range(n):
            t = k * settings.dt
            driver.advance(t, collect=False)
            if tampering is not None:
                tampering(driver)
            if bundles and not stopped:
                stopped = gen_trip_note(driver.gens_out(), after_gen_trip)
                if stopped:
                    model_updates.append({"t": t, "note": stopped, "rebuilt": False})
                    log.warning("t=%.2f: %s", t, stopped)
            lines = driver.model_lines_out()
            if update_models and bundles and lines != model_lines:
                model_lines = lines
                new, note = rebuild_for_lines(ps, lines, bundles, scheme, areas, settings, equivalent, estimator,
                                              state=state, pmu_noise=pmu_noise)
                model_updates.append({"t": t, "note": note, "rebuilt": new is not None})
                if new is not None:
                    bundles = new
                    runtimes = [ControllerRuntime(b, tau=tau) for b in bundles]
                elif not stopped:
                    stopped = no_model_note(note, after_gen_trip)
                    if stopped:
                        model_updates.append({"t": t, "note": stopped, "rebuilt": False})
                        log.warning("t=%.2f: %s", t, stopped)
            for rt in runtimes:
                x, y = driver.area_state(rt.name)
                now = driver.readings_at(t) if rt.needs_frames else None
                prev = driver.readings_at(max(t - rt.tau, 0.0)) if rt.needs_frames else None
                series = driver.readings_since(rt.dse.t, t) if rt.dse is not None else None
                try:
                    if stopped:
                        u = np.zeros(len(rt.b.u_index))
                    else:
                        u = rt.step(t, x, y, now, prev, series).u
                except MissingMeasurement as exc:
                    log.warning("%s: %s; zero input", rt.name, exc)
                    u = np.zeros(len(rt.b.u_index))
                driver.schedule(rt.name, t + delay, u)
            if progress is not None:
                progress(k + 1, n)
        driver.advance(T, collect=False)
        sim.finish()
    except RunStopped as exc:
        if on_stop == "raise":
            raise
        stop = exc
        log.info("%s", exc)
        if progress is not None:
            progress(n, n)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    res = RunResult(scheme=scheme, ps=ps, sim=sim, rec=sim.rec, bundles=bundles, wall_s=wall, truth=driver.truth,
                    stopped=stop, cpu_s=cpu)
    res.summary = summarize(res, scenario, settings, areas)
    res.summary["duration_requested_s"] = T
    res.summary["stopped"] = stop_record(stop)
    res.summary["state"] = state
    res.summary["pmu_noise"] = pmu_noise
    res.summary["pmu_rate"] = pmu_rate
    if state == "pmu" and bundles:
        res.summary["estimation"] = estimation_summary(res, clearing_time(scenario) + 0.2)
    res.summary["model_updates"] = model_updates
    if tamper is not None:
        res.summary["measurement_faults"] = dict(tamper.applied)
    res.summary["reports"] = sim.reports          # islands, units without load, protection trips
    res.summary["islands"] = sim.islands()
    return res


def _inject_grid_faults(sim: Simulator, scenario: Scenario):
    """Faults of the scenario's ``[[inject]]`` schedule: grid faults become plant events, PMU faults
    (``pmu_*`` on PMUs) go into the returned ``wams.tamper.MeasurementFaults``, the same library the
    WAMS process applies them with (None if there are none); the other kinds need the distributed
    runtime (``gridmpc launch``) and are skipped with a warning."""
    if not scenario.inject:
        return None
    from wams.tamper import STATE, MeasurementFaults

    from .faults import grid_events, schedule_from

    skipped = []
    tamper = None
    for spec in schedule_from(scenario.inject, f"{scenario.name} inject"):
        if spec.owner == "plant":
            for ev in grid_events(spec, spec.t or 0.0):
                sim.add_event(ev)
        elif spec.kind.startswith("pmu_") and spec.params.get("pmu") != STATE:
            tamper = tamper or MeasurementFaults(seed=7)
            t0 = spec.t or 0.0
            p = spec.params
            tamper.set_window(p["area"], p["pmu"], spec.kind[4:], t0, t0 + spec.duration, p.get("value"))
        else:
            skipped.append(spec.kind)
    if skipped:
        log.warning("in-process run: %d injected faults (%s) need gridmpc launch and are skipped",
                    len(skipped), ", ".join(sorted(set(skipped))))
    return tamper


class _Tampering:
    """Applies measurement faults to the driver's readings, every reporting instant once, in order
    (as the WAMS does to the frames in transit): the readings become the bus frames the WAMS
    would forward (``bus_schemas.PMUFrame``), the dropped ones disappear."""

    def __init__(self, tamper):
        self.tamper = tamper
        self.done = -1.0
        self.seq = 0

    def __call__(self, driver) -> None:
        from .driver import frame_of

        for k in sorted(driver.readings):
            if k <= self.done:
                continue
            out = {}
            for pid, r in driver.readings[k].items():
                self.seq += 1
                f = self.tamper.frame(frame_of(r, "plant", self.seq, r.t))
                if f is not None:
                    out[pid] = f
            driver.readings[k] = out
            self.done = k


def estimation_summary(res: RunResult, t0: float) -> dict:
    """Per controller: RMS errors of its state estimator against the plant's states from t0 on and
    its counters (``gridmpc.metrics.estimation_entry``, as the recorder of a distributed run)."""
    from area_controller.areas import inertia

    M = inertia(res.ps)
    ps = res.ps
    truth = {"t": np.array([r[0] for r in res.truth])}
    d_all = np.array([r[1] for r in res.truth])
    w_all = np.array([r[2] for r in res.truth])
    out = {}
    for b in res.bundles:
        d = b.dse
        if d is None or not d.history:
            continue
        for g, i in zip(d.gens, d.gidx):
            truth[f"delta_G{g}"], truth[f"omega_G{g}"] = d_all[:, i], w_all[:, i]
        cols, rows = estimate_table(d)
        out[b.name] = estimation_entry(cols, rows, truth, {g: M[ps.gen_idx[g]] for g in d.gens}, t0)
    return out


def clearing_time(scenario: Scenario) -> float:
    """End of the scenario's disturbance: its last event (0 if none); injected faults do not move it."""
    return max((e.t for e in scenario.events), default=0.0)


def summarize(res: RunResult, scenario: Scenario, settings: MPCSettings, areas="paper70-2areas") -> dict:
    from area_controller.areas import load_areas

    from .results import timeseries_table

    rec = res.rec
    t0 = clearing_time(scenario)
    cols, data = timeseries_table(res.ps, rec)
    tie = tie_column(cols)
    p12 = data[:, cols.index(tie)]
    modes = measured_modes({c: data[:, i] for i, c in enumerate(cols)}, [t for t, _ in res.sim.applied],
                           res.ps, load_areas(areas, res.ps) if isinstance(areas, str) else areas)
    times = np.concatenate([np.asarray(b.mpc.solve_times) for b in res.bundles]) if res.bundles else np.zeros(0)
    fails = sum(b.mpc.stats["failures"] + b.mpc.stats["late"] + b.mpc.stats["nonfinite"] for b in res.bundles)
    u_all = rec.u
    return {
        "case": res.ps.case.name, "scenario": scenario.name, "scheme": res.scheme,
        "areas": areas if isinstance(areas, str) else getattr(areas, "name", None),
        "duration_s": float(rec.t[-1]), "clearing_time_s": t0,
        "J_omega": j_omega(rec.t, rec.omega(), t0), "J_tie": j_tie(rec.t, p12, t0), "tie_line": tie[2:].replace("_", "-"),
        "J_osc": j_osc(rec.t, rec.omega(), t0, res.ps.mac.H / res.ps.mac.s),
        "modes_measured": modes,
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
