"""Controller side of the closed loop, shared by the in-process runner and the area-controller
process: from an area's state snapshot and its PMU readings to the inputs to apply.

Readings are anything with the attributes of a PMU frame (``vm``, ``va``, ``line_ids``, ``p``, ``q``,
``flags`` and a time stamp ``t_meas`` or ``t``): ``wams.pmu.PMUReading`` in process,
``bus_schemas.PMUFrame`` over the bus.

Degradation rules (each counted in ``rejected``, by reason):

* a reading is unusable, and treated as missing, when it is flagged (invalid, stale, clock
  unlocked), stamped at another time than the instant it is used for (too old or from the future),
  non-finite, or out of range (``vm`` outside [0, VM_MAX] pu, a flow above S_MAX pu);
* a state snapshot is unusable when it is non-finite, a speed deviation exceeds Y_MAX pu, or it
  repeats the previous snapshot exactly (frozen);
* with the snapshot unusable the controller predicts forward with its own model for at most
  MAX_PREDICT control periods (mode "predicting"), then raises MissingMeasurement: the caller
  sends zero (mode "fallback") until good data come back.
"""
from __future__ import annotations

import logging
from collections import Counter

import numpy as np

from area_controller.build import ControllerBundle, build_controllers
from area_controller.schemes import MPCSettings
from plant.network import Topology
from plant.system import PowerSystem
from plant.timing import TIME_TOL   # a reading must be stamped at the instant it is used for
from area_controller.estimators import BoundaryEstimator
from area_controller.schemes import StepInfo

from .readings import PROBLEMS, S_MAX, VM_MAX, gather, problems, unit_range  # noqa: F401  (VM_MAX, S_MAX: the rules)

PMU_RATE = 60.0       # frames/s per PMU by default (IEEE C37.118.1 on a 60 Hz system: 10 to 60)
PMU_INTERVAL = 1.0 / PMU_RATE   # s: reporting interval the boundary estimator differentiates over
MAX_PREDICT = 5       # control periods a controller may bridge with its own model's prediction
Y_MAX = 0.05          # pu (3 Hz): a speed deviation above this is bad data

_log = logging.getLogger(__name__)


class MissingMeasurement(Exception):
    """A reading the controller needs is not there (lost, late, invalid)."""


class ControllerRuntime:
    def __init__(self, bundle: ControllerBundle, tau: float = PMU_INTERVAL):
        self.b = bundle
        self.tau = tau
        self.dse = bundle.dse
        if self.dse is not None:
            needed = bundle.estimator.needed
            self._own_names = [needed[i] for i in bundle.own_pos]
            a = bundle.area
            self._gen_ids = [f"G{g}" for g in a.generators]
            self._tcsc_ids = [(f"B{f}", f"{f}-{t}", f"B{t}") for _i, f, t in self.dse.tcsc]
            self._speed_names = [f"G{g}.omega" for g in a.generators]
        self.ties = [(f"B{t.bus}", f"{t.bus}-{t.far}") for t in bundle.area.ties]
        self._tie_ids = [p for p, _ in self.ties]
        self._tie_lines = [lid for _, lid in self.ties]
        self._tie_first = np.array(sorted({p: k for k, p in reversed(list(enumerate(self._tie_ids)))}.values()),
                                   int)                        # each tie PMU's first entry
        self._plans: dict = {}   # gridmpc.readings index plans of the plant's reading sets
        self.boundary = isinstance(bundle.estimator, BoundaryEstimator)
        self.needs_frames = self.boundary or bundle.mpc.use_ties
        self.n_pred = 0          # consecutive steps bridged by prediction
        self.rejected = Counter()  # reason -> readings or snapshots rejected
        self._last_x: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.b.name

    def reading_problem(self, f, t: float | None) -> str | None:
        """Why reading ``f`` cannot be used at instant ``t`` (None if it can): ``gridmpc.readings``'s
        rules on one reading."""
        return PROBLEMS[int(problems(gather({"f": f}, ["f"]), t)[0])] or None

    def _count(self, prefix: str, code: np.ndarray) -> None:
        """Count the rejected readings by reason (``code``: ``gridmpc.readings.PROBLEMS`` codes)."""
        for c in np.unique(code[code > 0]).tolist():
            self.rejected[f"{prefix}{PROBLEMS[c]}"] += int(np.count_nonzero(code == c))

    def tie_phasors(self, frames: dict, t: float | None = None):
        """Voltage at the area end of each tie and the power entering it, from the bus PMUs (NaN
        where a reading is missing or unusable at instant ``t``: see the module docstring)."""
        g = gather(frames, self._tie_ids, self._tie_lines, plan_cache=self._plans)
        code = problems(g, t)
        self._count("reading_", code[self._tie_first])       # each PMU once
        use = g.present & (code == 0) & ~np.isnan(g.line_S)
        Va = np.where(use, g.V, np.nan + 0j)
        Sa = np.where(use, g.line_S, np.nan + 0j)
        return Va, Sa

    def state_problem(self, x: np.ndarray, y: np.ndarray | None) -> str | None:
        """Why a state snapshot cannot be used (None if it can)."""
        x = np.asarray(x, float)
        if x.shape != (len(self.b.ext_pos),):
            return "layout"
        if not x.size:
            return None
        if not np.isfinite(x).all() or (y is not None and not np.isfinite(y).all()):
            return "nonfinite"
        if y is not None and np.any(np.abs(y) > Y_MAX):
            return "range"
        if self._last_x is not None and np.array_equal(x, self._last_x):
            return "frozen"
        return None

    # ------------------------------------------------------------------ PMU state estimation
    def feed(self, series) -> None:
        """Pass the frames of every reporting instant not yet seen (``series``: (stamp, {pmu id:
        frame}) in time order) to the area's state estimator; a frame the degradation rules reject
        is a missing one for it."""
        dse = self.dse
        if dse is None or not series:
            return
        ng = len(self._gen_ids)
        nt = len(self._tcsc_ids)
        for ts, frames in series:
            if dse.t is not None and ts <= dse.t + TIME_TOL:
                continue
            g = gather(frames, self._gen_ids, plan_cache=self._plans)
            code = problems(g, ts)
            code[(code == 0) & unit_range(g)] = PROBLEMS.index("range")
            self._count("unit_reading_", code[g.present])
            ok = g.present & (code == 0)
            V = np.zeros(ng, complex)
            S = np.zeros(ng, complex)
            V[ok] = g.V[ok]
            S[ok] = g.gen_S[ok]
            fq = np.where(ok, g.freq, np.nan)
            tm = None
            if nt:
                Vf, Vt, Sf, tok = (np.zeros(nt, complex), np.zeros(nt, complex), np.zeros(nt, complex),
                                   np.zeros(nt, bool))
                for k, (pf, lid, pt) in enumerate(self._tcsc_ids):
                    ff, ft = frames.get(pf), frames.get(pt)
                    if ff is None or ft is None or self.reading_problem(ff, ts) or self.reading_problem(ft, ts):
                        continue
                    try:
                        j = list(ff.line_ids).index(lid)
                    except ValueError:
                        continue
                    Vf[k], Vt[k] = ff.vm * np.exp(1j * ff.va), ft.vm * np.exp(1j * ft.va)
                    Sf[k] = ff.p[j] + 1j * ff.q[j]
                    tok[k] = True
                tm = (Vf, Vt, Sf, tok)
            u = dse.u_at(dse.t) if dse.t is not None else np.zeros(len(dse.inputs))
            dse.step(ts, V, S, ok, fq, u, tm)

    def own_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """(own states in the estimator's ``needed`` order at the own positions, own speed
        deviations) from the state estimator; MissingMeasurement if a unit is unobservable."""
        dse = self.dse
        lost = dse.unobservable()
        if lost:
            self.rejected["unit_unobservable"] += 1
            raise MissingMeasurement(f"units {', '.join(lost)} unobservable (no usable PMU frame for "
                                     f"{dse.s.unobservable_after:g} s)")
        return dse.values(self._own_names), dse.values(self._speed_names) - 1.0

    def estimate(self, t, x_data, frames_now, frames_prev):
        """(x_hat, p): model state and tie-power deviations from the data; MissingMeasurement if
        something needed is not there."""
        b = self.b
        if x_data is None and (self.dse is None or b.ext_pos.size):
            raise MissingMeasurement("no state snapshot")
        if x_data is None:
            x_data = np.zeros(0)
        why = self.state_problem(x_data, None)
        if why is not None:
            self.rejected[f"state_{why}"] += 1
            raise MissingMeasurement(f"state snapshot unusable ({why})")
        self._last_x = np.array(x_data, float)
        if self.dse is not None:
            own, self._y_est = self.own_estimate()
            full = np.empty(len(b.estimator.needed))
            full[b.own_pos] = own
            full[b.ext_pos] = x_data
            x_data = full
        p = None
        Va = Sa = None
        if self.needs_frames:
            Va, Sa = self.tie_phasors(frames_now or {}, t)
        if self.boundary:
            Vp, Sp = self.tie_phasors(frames_prev or {}, max(t - self.tau, 0.0) if frames_prev is not frames_now else t)
            xhat = b.estimator.estimate(t, x_data, Va, Sa, Vp, Sp, self.tau, b.mpc.predicted_state())
        else:
            xhat = b.estimator.estimate(t, x_data)
        if b.mpc.use_ties:
            p = Sa.real - b.model.p0
            miss = ~np.isfinite(p)
            if miss.any():       # an unread tie: the model's own value for it
                p[miss] = (b.model.Ct @ xhat)[miss]
        return xhat, p

    def step(self, t: float, x_data: np.ndarray | None, y: np.ndarray | None, frames_now: dict | None,
             frames_prev: dict | None, series=None) -> StepInfo:
        """The move at t. Missing data are bridged with the model's own prediction for up to
        MAX_PREDICT steps (mode "predicting"); after that MissingMeasurement propagates (the caller
        sends zero). ``series``: the frames of the reporting instants up to t (see :meth:`feed`),
        for a controller that estimates its own state from PMUs (then ``y`` is not used)."""
        self.feed(series)
        try:
            info = self._step(t, x_data, y, frames_now, frames_prev)
        except MissingMeasurement:
            if self.dse is not None:
                self.dse.command(t + self.b.mpc.settings.delay, np.zeros(len(self.b.u_index)))
            raise
        if self.dse is not None:
            self.dse.command(t + self.b.mpc.settings.delay, info.u)
        return info

    def _step(self, t, x_data, y, frames_now, frames_prev) -> StepInfo:
        b = self.b
        if self.dse is not None:
            y = None
        if x_data is not None and y is not None:
            why = self.state_problem(x_data, y)
            if why in ("nonfinite", "range"):
                self.rejected[f"state_{why}"] += 1
                x_data = None
        try:
            xhat, p = self.estimate(t, x_data, frames_now, frames_prev)
            self.n_pred = 0
        except MissingMeasurement:
            xp = b.mpc.predicted_state()
            if xp is None or self.n_pred >= MAX_PREDICT:
                raise
            self.n_pred += 1
            info = b.mpc.step(xp, b.model.Cy @ xp, b.model.Ct @ xp if b.mpc.use_ties else None, t)
            if info.mode == "mpc":
                info.mode = "predicting"
            return info
        if self.dse is not None:
            y = self._y_est
        return b.mpc.step(xhat, y, p, t)


# ---------------------------------------------------------------------------------- topology
def rebuild_for_lines(ps: PowerSystem, lines: frozenset, bundles: list[ControllerBundle], scheme: str, areas,
                      settings: MPCSettings, equivalent: str = "aggregate", estimator: str = "boundary",
                      only: str | None = None, state: str = "ideal", pmu_noise: float = 0.0):
    """Controllers of ``scheme`` rebuilt for the grid with the line rows ``lines`` out of service
    (linearized at that topology's power flow: :meth:`PowerSystem.after`). Returns (bundles, note);
    bundles is None, with the reason in the note, when the new grid has no power flow (an island),
    the build fails, or the new controllers would not fit the plant's view of the old ones (other
    inputs or states): the old ones then go on. ``only``: rebuild just this area's controller
    (``bundles`` then holds just the running one). Used alike by the in-process runner and the
    area-controller process, each when the lines out of service of its state snapshot change."""
    return rebuild_for_topology(ps, Topology(lines_out=frozenset(lines)), bundles, scheme, areas, settings,
                                equivalent, estimator, only, state, pmu_noise)


def rebuild_for_topology(ps: PowerSystem, topo: Topology, bundles: list[ControllerBundle], scheme: str, areas,
                         settings: MPCSettings, equivalent: str = "aggregate", estimator: str = "boundary",
                         only: str | None = None, state: str = "ideal", pmu_noise: float = 0.0):
    """:func:`rebuild_for_lines` for a whole topology: None with a note for one that still holds a
    fault, tripped machines or load steps (no steady state of this kind)."""
    if topo.faults or topo.stub_faults:
        return None, "fault on: models kept"
    ps_new = ps.after(topo)
    if ps_new is None:
        return None, NO_STEADY_STATE + " (machines out, load steps, an island, or no power flow): models kept"
    lines = ps_new.case.name.split(" without ")[-1] if ps_new is not ps else "none"
    try:
        new = build_controllers(ps_new, scheme, areas if isinstance(areas, str) or areas is None else areas.name,
                                settings, equivalent=equivalent, estimator=estimator,
                                only=only if scheme != "central" else None, state=state, pmu_noise=pmu_noise)
    except Exception as exc:  # noqa: BLE001 - any failure keeps the running controllers
        return None, f"rebuild for lines out {lines} failed ({exc}): models kept"
    if len(new) != len(bundles):
        return None, "rebuilt controllers do not match the running ones: models kept"
    for old, b in zip(bundles, new):
        if (old.name != b.name or list(old.model.input_names) != list(b.model.input_names)
                or not np.array_equal(np.asarray(old.estimator.cols), np.asarray(b.estimator.cols))):
            return None, f"rebuilt {b.name} does not match the running one: models kept"
    for old, b in zip(bundles, new):
        if old.dse is not None and b.dse is not None:
            b.dse = old.dse       # the units' estimators do not depend on the network: they go on
    _log.info("controllers rebuilt for the grid with lines out: %s", lines)
    return new, f"models rebuilt for lines out: {lines}"


AFTER_GEN_TRIP = ("stop", "keep")

#: how :func:`rebuild_for_topology`'s note starts when the new grid has no steady state to model
NO_STEADY_STATE = "no steady state for this topology"


def no_model_note(note: str, policy: str) -> str | None:
    """What a controller does when a line switching left a grid its model cannot be rebuilt for
    because it has no steady state (``note`` from :func:`rebuild_for_lines`: an island, or no power
    flow at the nominal loads, as after 45-51 on paper70, where A5's export exceeds what the
    remaining path carries). With ``policy`` "stop" (the default of ``--after-gen-trip``) it stops
    as after a generator trip, PSSs only: its models of the intact grid no longer fit, and with
    them coord2 made G1-G13 slip 0.7 s earlier than the PSSs alone on 45-51 (2.68 s against 3.35 s);
    "keep" goes on with them. Returns the note of a stop, or None."""
    if policy not in AFTER_GEN_TRIP:
        raise ValueError(f"after_gen_trip must be one of {AFTER_GEN_TRIP}, got {policy!r}")
    if policy == "keep" or not note.startswith(NO_STEADY_STATE):
        return None
    return ("the grid after this switching has no steady state (an island or no power flow at the nominal "
            "loads): no model fits it; controller stopped, PSSs only")


def gen_trip_note(gens_out: frozenset, policy: str) -> str | None:
    """What a controller does when the generators ``gens_out`` (numbers) are tripped: its model
    (own units and the neighbours' equivalents alike) still holds them, and no rebuild follows a
    machine outage. ``policy`` "stop" (default): it stops and sends zero from then on, the PSSs go on
    alone (on paper70, tripping G12 with the models kept makes every MPC scheme collapse the voltages
    within seconds); "keep": it goes on with the old model (after smaller trips J_omega then falls
    far below the PSSs', but by holding the frequency at 1 pu through lower voltages, not by
    damping: see the README). Returns the note of a stop, or None."""
    if policy not in AFTER_GEN_TRIP:
        raise ValueError(f"after_gen_trip must be one of {AFTER_GEN_TRIP}, got {policy!r}")
    if not gens_out or policy == "keep":
        return None
    names = ", ".join(f"G{g}" for g in sorted(gens_out))
    return f"{names} tripped or islanded: the model no longer fits the grid; controller stopped, PSSs only"
