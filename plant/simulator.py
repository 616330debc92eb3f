"""Time integration: PST's fixed-step Heun predictor-corrector, with two step modes.

``uniform`` (default, for closed-loop use): steps of h; a step is shortened to land exactly on an
event time; both stages of a step use the network in force at its start, and an event switches the
network between steps (a clean treatment of the algebraic discontinuity).

``pst`` (``--pst-steps``): PST's s_simu grid from a (start time, h) schedule, each interval divided
into n = floor(length/h) >= 1 equal steps. The corrector stage picks its network by time as PST 4
does: at t_k + h_nominal on an interval's last step (so, in floating point, the step ending at 0.10 s
keeps the pre-fault network while the one ending at 0.20 s already sees the post-clearing one). On a
PST-compatible case (option ``pst_compat``) PST's stage ordering is also reproduced: the algebraic
static exciter reads the PSS output of the previous stage in the predictor evaluation and an
uncomputed (zero) PSS output in the corrector evaluation. This matches PST's own run of data16m to
~1e-9 pu, but it is an artifact (it changes the G9 loop gain), so uniform mode never does it.

In both modes a sample is recorded at every step start from the first-stage evaluation (states and
the algebraic solution at t_k, with the post-event network at a switching instant, like PST's log).
Inputs are held constant over each step (zero-order hold); :meth:`Simulator.advance` integrates to a
given time with the inputs set by :meth:`Simulator.set_inputs`.
"""
from __future__ import annotations

import math
import time

import numpy as np

from .errors import NetworkSolutionError, RunStopped, ScenarioError, SettingsError, SimulationError
from .network import Topology
from .checks import check_duration, check_step
from .scenario import Event, Scenario, apply_event, check_event, make_event, pst_time_grid
from .timing import TIME_TOL  # noqa: F401 - also imported from here
from .system import Evaluation, PowerSystem

OUT_OF_STEP = ("stop", "trip")
_max, _min = np.maximum.reduce, np.minimum.reduce


def _bus_list(buses: list[int], every: list[int]) -> str:
    """'bus 53', 'buses 1, 2, 25' or, for most of the system, 'every bus but 53'."""
    if len(buses) > 8 and len(buses) > len(every) / 2:
        rest = sorted(set(every) - set(buses))
        return "every bus" + (" but " + ", ".join(map(str, rest)) if rest else "")
    return ("buses " if len(buses) > 1 else "bus ") + ", ".join(map(str, buses))


def unit_list(names: list[str]) -> str:
    """'G9', 'G14, G16' or 'G1-G13' (runs of consecutive unit numbers as ranges)."""
    nums = sorted(int(n[1:]) for n in names)
    out, i = [], 0
    while i < len(nums):
        j = i
        while j + 1 < len(nums) and nums[j + 1] == nums[j] + 1:
            j += 1
        out.append(f"G{nums[i]}" if j - i < 2 else f"G{nums[i]}-G{nums[j]}")
        if 0 < j - i < 2:
            out[-1:] = [f"G{v}" for v in nums[i:j + 1]]
        i = j + 1
    return ", ".join(out)


def _losing_group(dev: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Indices of the units that lose synchronism: the machines split at the widest gap between
    their sorted angles (deviations from the centre of inertia, rad), and the side with the smaller
    inertia is the group that slips against the rest."""
    order = np.argsort(dev)
    k = int(np.argmax(np.diff(dev[order]))) + 1
    low, high = order[:k], order[k:]
    return np.sort(low if H[low].sum() < H[high].sum() else high)


class Recorder:
    """Samples of a run; grows by doubling. ``arrays()`` returns trimmed arrays.

    Bus voltages are kept as the network solution of each sample (internal voltages psi and
    retained-node voltages V_n, with the network they belong to) and expanded to every bus
    (V = R1 psi + R2 V_n) on first read, in one product per network segment."""

    def __init__(self, sim: "Simulator", capacity: int = 1024):
        self.sim = sim
        ps = sim.ps
        self.n = 0
        self.cap = capacity
        self.ng = ps.mac.n
        self.nb = ps.case.n("bus")
        self.n_ret = ps.network.retained.size
        self._t = np.zeros(capacity)
        self._x = np.zeros((capacity, ps.n_states))
        self._u = np.zeros((capacity, ps.n_inputs))
        self._psi = np.zeros((capacity, self.ng), complex)
        self._vn = np.zeros((capacity, self.n_ret), complex)
        self._pe = np.zeros((capacity, self.ng))
        self._qe = np.zeros((capacity, self.ng))
        self._vex = np.zeros((capacity, self.ng))
        self._lines = np.zeros((capacity, len(sim.monitor)), complex)
        self._segments: list[tuple[int, object]] = []   # (first row, network) of each stretch
        self._V = np.zeros((0, self.nb), complex)         # expanded bus voltages of rows < _v_done
        self._v_done = 0

    def _grow(self):
        self.cap *= 2
        for k in ("_t", "_x", "_u", "_psi", "_vn", "_pe", "_qe", "_vex", "_lines"):
            a = getattr(self, k)
            b = np.zeros((self.cap,) + a.shape[1:], a.dtype)
            b[: self.n] = a[: self.n]
            setattr(self, k, b)

    def note_network(self, net) -> None:
        """The samples from the next one on belong to network ``net``."""
        if not self._segments or self._segments[-1][1] is not net:
            if self._segments and self._segments[-1][0] == self.n:
                self._segments[-1] = (self.n, net)
            else:
                self._segments.append((self.n, net))

    def add(self, t, x, u, ev: Evaluation, lines, net):
        if self.n == self.cap:
            self._grow()
        self.note_network(net)
        i = self.n
        self._t[i] = t
        self._x[i] = x
        self._u[i] = u
        self._psi[i] = ev.psi
        self._vn[i, : ev.Vn.size] = ev.Vn
        self._pe[i] = ev.alg.pelect
        self._qe[i] = ev.alg.qelect
        self._vex[i] = ev.vex
        self._lines[i] = lines
        self.n += 1

    @property
    def V(self) -> np.ndarray:
        """Bus voltage phasors [pu] of every sample (rows) and bus (columns, case order)."""
        if self._v_done < self.n:
            if self._V.shape[0] < self.n:                 # grows by doubling, like the samples
                V = np.zeros((max(self.cap, 2 * self._V.shape[0]), self.nb), complex)
                V[: self._v_done] = self._V[: self._v_done]
                self._V = V
            V = self._V
            bounds = [s for s, _ in self._segments[1:]] + [self.n]
            for (a, net), b in zip(self._segments, bounds):
                a, b = max(a, self._v_done), min(b, self.n)
                if a >= b:
                    continue
                k = net.n
                V[a:b] = self._psi[a:b] @ net.R1[: self.nb].T + self._vn[a:b, :k] @ net.R2[: self.nb].T
            self._v_done = self.n
        return self._V[: self.n]

    @property
    def t(self):
        return self._t[: self.n]

    @property
    def x(self):
        return self._x[: self.n]

    @property
    def u(self):
        return self._u[: self.n]

    @property
    def pe(self):
        return self._pe[: self.n]

    @property
    def qe(self):
        return self._qe[: self.n]

    @property
    def vex(self):
        return self._vex[: self.n]

    @property
    def lines(self):
        return self._lines[: self.n]

    def state(self, name: str) -> np.ndarray:
        return self.x[:, self.sim.ps.index(name)]

    def omega(self) -> np.ndarray:
        ps = self.sim.ps
        return self.x[:, ps.slices["mac"]][:, ps.mac.n: 2 * ps.mac.n]

    def delta(self) -> np.ndarray:
        ps = self.sim.ps
        return self.x[:, ps.slices["mac"]][:, : ps.mac.n]

    def line(self, name: str) -> np.ndarray:
        """Complex power of a monitored line, e.g. ``"1-2"`` (at bus 1 toward bus 2)."""
        return self.lines[:, self.sim.monitor_names.index(name)]

    def bus_frequency(self) -> np.ndarray:
        """Bus frequencies [pu] from the backward difference of the unwrapped bus angles."""
        th = np.unwrap(np.angle(self.V), axis=0)
        f = np.ones_like(th)
        if self.n > 1:
            dt = np.diff(self.t)[:, None]
            with np.errstate(divide="ignore", invalid="ignore"):
                f[1:] = 1.0 + np.where(dt > 0, np.diff(th, axis=0) / np.where(dt > 0, dt, 1.0), 0.0) / self.sim.ps.omega_b
        return f


class Simulator:
    """Integrates a PowerSystem through a scenario.

    Parameters
    ----------
    ps : the system; scenario : events (None = no events)
    step : uniform step [s] (ignored with ``pst_steps``)
    pst_steps : use the scenario's PST step schedule (each interval's step capped at the case's
        ``max_step`` option, if it has one)
    monitor : lines to record, as "a-b" (measured at a toward b); default :meth:`default_monitor`
    tol : network mismatch tolerance [pu current]
    jit : use the compiled step of :mod:`plant.jit` where it applies (None: when numba is there and
        ``GRIDMPC_JIT`` is not 0); the numpy path does every other step
    out_of_step : what a loss of synchronism does (a unit's rotor angle more than ``sync_limit``
        from its island's centre of inertia, inertia-weighted): ``"stop"`` ends the run with
        :class:`RunStopped` (kind ``loss_of_synchronism``), ``"trip"`` trips the units beyond the
        limit (an out-of-step relay) and goes on
    overspeed_trip : speed [pu] above which a unit is tripped (None: no overspeed protection)
    sync_limit : the loss-of-synchronism criterion [rad] (default pi: 180 degrees)

    What happens along the way is in :attr:`reports` (islands formed, buses de-energised, units
    left without load, losses of synchronism, protection trips; each a dict with t, kind, message)
    and :meth:`islands` (every island with its buses, machines, the time it formed and, if it
    did not last, the time it ended). A run
    that cannot go on raises :class:`plant.errors.RunStopped` (also kept in :attr:`stopped`); the
    recorder keeps the samples up to then.
    """

    DEFAULT_MONITOR = ("1-2", "9-8", "1-27")

    def __init__(self, ps: PowerSystem, scenario: Scenario | None = None, step: float = 0.005,
                 pst_steps: bool = False, monitor=None, tol: float = 1e-7, record: bool = True,
                 jit: bool | None = None, out_of_step: str = "stop", overspeed_trip: float | None = None,
                 sync_limit: float = math.pi):
        check_step(step)
        if out_of_step not in OUT_OF_STEP:
            raise SettingsError(f"out_of_step must be one of {', '.join(OUT_OF_STEP)}, got {out_of_step!r}")
        if overspeed_trip is not None and not (isinstance(overspeed_trip, (int, float))
                                               and math.isfinite(overspeed_trip) and overspeed_trip > 1.0):
            raise SettingsError(f"overspeed_trip must be a speed above 1 pu, got {overspeed_trip!r}")
        if not (isinstance(sync_limit, (int, float)) and 0 < sync_limit < 100):
            raise SettingsError(f"sync_limit must be a positive angle in rad, got {sync_limit!r}")
        self.out_of_step = out_of_step
        self.overspeed_trip = None if overspeed_trip is None else float(overspeed_trip)
        self.sync_limit = float(sync_limit)
        self.reports: list[dict] = []
        self.island_log: list[dict] = []
        self.stopped: RunStopped | None = None
        self.ps = ps
        self.scenario = scenario or Scenario(name="flat")
        self.h = float(step)
        self.pst_steps = bool(pst_steps)
        ms = ps.case.option("max_step")
        self.max_step = None if ms is None else float(ms)   # the case's cap on PST schedule steps
        # PST's stage ordering (see _step) is reproduced with its step schedule on PST-compatible cases
        self.pst_stages = self.pst_steps and ps.pst_compat
        self._grid = None
        if self.pst_steps and not self.scenario.pst_steps:
            raise SettingsError(f"scenario '{self.scenario.name}' has no pst_steps schedule")
        self.tol = tol
        self.events: list[Event] = self.scenario.sorted_events()
        for ev in self.events:
            check_event(ps.network, ev, ps.gen_numbers)
        self.monitor_names = list(monitor if monitor is not None else self.default_monitor(ps))
        self._monitor_rows()
        self.t = 0.0
        self.x = ps.x0.copy()
        self.u = ps.u0.copy()
        self.topo = Topology()
        self._ev_i = 0
        self.net = ps.network.reduced(self.topo)
        self._used_nets = {id(self.net)}      # networks whose solver state this run has reset
        self.net.reset_solver()
        self.frozen = None
        self.Vn = ps.Vn0.copy()
        self.pss_prev = np.zeros(ps.pss.n)
        self._zero_pss = np.zeros(ps.pss.n)
        self._anchor: Evaluation | None = None   # last solution on self.net (seeds the next solve)
        self.applied: list[tuple[float, str]] = []
        self.rec = Recorder(self) if record else None
        self.n_steps = 0
        self.wall = 0.0
        m = ps.mac
        self._delta = slice(ps.slices["mac"].start, ps.slices["mac"].start + m.n)
        self._omega = slice(ps.slices["mac"].start + m.n, ps.slices["mac"].start + 2 * m.n)
        self._Hsys = m.H / m.s                      # inertia constants on the system base [s]
        self._islands_seen: dict = {}
        self._note_islands(0.0, initial=True)
        for name in ps.starting_motors:   # the case's own disturbance at t = 0 (PST mac_ind)
            self._report(0.0, "motor_start", f"t = 0 s: {name} starts from standstill (its share of the bus "
                                             f"load is 0, PST ind_con column 15)", motor=name)
        self._apply_events_upto(0.0)
        from . import jit as _jit

        use = _jit.StepKernel.usable(self) if jit is None else (bool(jit) and _jit.StepKernel.usable(self))
        self.kernel = _jit.make_kernel(self) if use else None

    # ---------------------------------------------------------------- monitored lines
    @classmethod
    def default_monitor(cls, ps: PowerSystem) -> list[str]:
        """The case's monitored lines (its ``monitor`` option, PST's lmon_con), else those of
        :data:`DEFAULT_MONITOR` (the NETS-NYPS ties) the case has."""
        mon = ps.case.option("monitor")
        if mon is not None:
            return list(mon)
        net = ps.network
        return [n for n in cls.DEFAULT_MONITOR
                if net.line_rows(*(int(v) for v in n.split("-"))) or tuple(int(v) for v in n.split("-")) in net.case.line_alias]

    def _monitor_rows(self):
        net = self.ps.network
        rows, at_from, owner = [], [], []
        for k, name in enumerate(self.monitor_names):
            try:
                a, b = (int(v) for v in name.split("-"))
            except ValueError:
                raise SettingsError(f"monitored line {name!r} must look like '1-2'") from None
            cand = net.line_rows(a, b)
            if not cand and (a, b) in net.case.line_alias:
                a2, b2 = net.case.line_alias[(a, b)]
                cand = net.line_rows(a2, b2)
            if not cand:
                raise SettingsError(f"monitored line {name}: no such line in case {net.case.name}")
            ai = net.idx[a]
            for r in cand:
                rows.append(r)
                at_from.append(net.lf[r] == ai)
                owner.append(k)
        self._mon_rows = np.array(rows, int)
        self._mon_from = np.array(at_from, bool)
        self._mon_owner = np.array(owner, int)
        self._flow_plans: dict[int, tuple] = {}
        # parallel circuits add up into one monitored name
        if len(set(owner)) == len(owner) and owner == sorted(owner):
            self._mon_sum = None
        else:
            self._mon_sum = np.zeros((len(self.monitor_names), len(owner)))
            self._mon_sum[self._mon_owner, np.arange(len(owner))] = 1.0
        self.monitor = self.monitor_names

    def _flow_plan(self, net):
        """The monitored lines' flow plan on network ``net`` (built on first use)."""
        entry = self._flow_plans.get(id(net))
        if entry is None or entry[0] is not net:
            entry = self._flow_plans[id(net)] = (net, self.ps.network.solution_flow_plan(net, self._mon_rows,
                                                                                         self._mon_from))
        return entry[1]

    def _line_flows(self, ev: Evaluation, net) -> np.ndarray:
        """Complex power of the monitored lines [pu] at this evaluation."""
        S = self.ps.network.flows_from_solution(self._flow_plan(net), ev.psi, ev.Vn)
        return S if self._mon_sum is None else self._mon_sum @ S

    # ---------------------------------------------------------------- events and inputs
    def _apply_events_upto(self, t: float) -> bool:
        changed = False
        while self._ev_i < len(self.events) and self.events[self._ev_i].t <= t + TIME_TOL:
            ev = self.events[self._ev_i]
            self.topo = apply_event(self.topo, ev, self.ps.network, self.ps.gen_idx)
            self.applied.append((ev.t, ev.describe()))
            self._ev_i += 1
            changed = True
        if changed:
            self.net = self._network(self.topo, t)
            self.frozen = self.ps.frozen_mask(self.topo.gens_out)
            self._anchor = None
            if self.Vn.size != self.net.n:
                self.Vn = np.ones(self.net.n, complex)
            self._note_islands(ev.t)
        return changed

    # ---------------------------------------------------------------- islands, synchronism, protection
    def _report(self, t: float, kind: str, message: str, **info) -> None:
        self.reports.append({"t": float(t), "kind": kind, "message": message, **info})

    def _names(self, gens) -> list[str]:
        return [f"G{int(self.ps.mac.mac[g])}" for g in gens]

    def _note_islands(self, t: float, initial: bool = False) -> None:
        """Log the islands of the current network that are new, the buses newly de-energised and
        the units left without load (and trip those above the overspeed limit later)."""
        net = self.net
        bn = self.ps.bus_numbers
        dead = set(int(b) for b in bn[net.deenergised]) if net.deenergised is not None else set()
        now = {tuple(buses.tolist()): gens for buses, gens in net.islands}
        for entry in self.island_log:        # islands that ended at this switching; units lost
            key = entry["_key"]
            if "to_t" in entry:
                continue
            if key not in now:
                entry["to_t"] = float(t)
                self._islands_seen.pop(key, None)
            else:
                entry["machines"] = self._names(now[key])
        for buses, gens in net.islands:
            key = tuple(buses.tolist())
            if key in self._islands_seen:
                continue
            self._islands_seen[key] = t
            entry = {"from_t": float(t), "buses": [int(b) for b in bn[buses]], "machines": self._names(gens)}
            self.island_log.append(entry)
            entry["_key"] = key
            if initial and len(net.islands) == 1:
                continue
            load = float(np.sum(np.abs(self.ps.network.Pl[buses]) + np.abs(self.ps.network.Ql[buses])))
            for b, dP, dQ in self.topo.load_delta:
                if b in set(buses.tolist()):
                    load += abs(dP) + abs(dQ)
            where = _bus_list(entry["buses"], [int(v) for v in bn])
            units = ", ".join(entry["machines"])
            self._report(t, "island", f"t = {t:g} s: island of {where} with {units} runs on its own "
                                      f"(own frequency and angle reference)", buses=entry["buses"],
                         machines=entry["machines"])
            if load < 1e-9:
                self._report(t, "unit_without_load",
                             f"t = {t:g} s: {units} left without load (island of {where}); "
                             + ("it accelerates until its governor holds it or the overspeed trip acts"
                                if self.overspeed_trip else "it accelerates until its governor holds it "
                                "(no overspeed trip set)"), machines=entry["machines"], buses=entry["buses"])
        gone = dead - self._dead_reported if hasattr(self, "_dead_reported") else dead
        self._dead_reported = dead
        if gone:
            lst = sorted(gone)
            self._report(t, "de-energised", f"t = {t:g} s: {_bus_list(lst, [int(v) for v in bn])} "
                                            f"{'are' if len(lst) > 1 else 'is'} left without generation and "
                                            f"de-energised (loads lost)", buses=lst)

    def islands(self) -> list[dict]:
        """Every island of the run: buses, machines, from_t and (when it ended) to_t [s]."""
        return [{k: v for k, v in e.items() if k != "_key"} for e in self.island_log]

    def _check_after_step(self) -> None:
        """Loss of synchronism (rotor angle from the island's centre of inertia beyond sync_limit)
        and overspeed, after every step (cheap unless the angles spread over sync_limit)."""
        x = self.x
        d = x[self._delta]
        if self.overspeed_trip is not None and _max(x[self._omega]) > self.overspeed_trip:
            w = x[self._omega]
            live = np.ones(w.size, bool)
            live[list(self.topo.gens_out)] = False
            fast = np.flatnonzero(live & (w > self.overspeed_trip))
            if fast.size:
                self._trip(fast, "overspeed_trip", f"speed above {self.overspeed_trip:g} pu "
                           f"({', '.join(f'{n} {w[g]:.3f} pu' for n, g in zip(self._names(fast), fast))})")
                return
        if _max(d) - _min(d) <= self.sync_limit:
            return
        lost, detail = [], []
        for buses, gens in self.net.islands:
            if gens.size < 2:
                continue
            H = self._Hsys[gens]
            dg = d[gens]
            dev = dg - float(H @ dg) / float(H.sum())
            k = np.flatnonzero(np.abs(dev) > self.sync_limit)
            if k.size:
                lost.extend(gens[_losing_group(dev, H)].tolist())
                detail.extend(f"{n} {math.degrees(v):+.0f} deg" for n, v in zip(self._names(gens[k]), dev[k]))
        if not lost:
            return
        units = unit_list(self._names(lost))
        crit = (f"rotor angle more than {math.degrees(self.sync_limit):.0f} degrees from the island's centre "
                f"of inertia: {'; '.join(detail)}")
        if self.out_of_step == "trip":
            self._trip(np.array(lost), "out_of_step_trip", crit, los=True)
            return
        msg = f"loss of synchronism at t = {self.t:.3f} s: {units} ({crit})"
        self._report(self.t, "loss_of_synchronism", msg, machines=self._names(lost), criterion=crit)
        try:
            self.finish()          # the record ends with the sample at the stop (the angle past the limit)
        except SimulationError:    # pragma: no cover - the state at a slip is finite and solvable
            pass
        raise RunStopped("loss_of_synchronism", self.t, msg, {"machines": self._names(lost), "criterion": crit})

    def _trip(self, gens, kind: str, why: str, los: bool = False) -> None:
        """Trip units now (a protection's decision): reported, then applied as trip_gen events."""
        names = self._names(gens)
        if los:
            self._report(self.t, "loss_of_synchronism", f"loss of synchronism at t = {self.t:.3f} s: "
                         f"{', '.join(names)} ({why})", machines=names, criterion=why)
        self._report(self.t, kind, f"t = {self.t:.3f} s: {', '.join(names)} tripped: {why}", machines=names)
        for g in gens:
            self.add_event(make_event({"t": self.t, "kind": "trip_gen", "gen": int(self.ps.mac.mac[g])}))
        self._apply_events_upto(self.t)

    def _stop(self, exc: Exception) -> RunStopped:
        """The RunStopped for an error raised while integrating from self.t: what was being done
        (time, the last event), the bus, the island."""
        if isinstance(exc, RunStopped):
            self.stopped = exc
            return exc
        last = f"after {self.applied[-1][1]}" if self.applied else "before any event"
        ctx = f"t = {self.t:.4f} s, {last}"
        info = {}
        if isinstance(exc, NetworkSolutionError):
            info = {"bus": exc.bus, "mismatch_pu": exc.mismatch}
            island = None
            if len(self.net.islands) > 1 and exc.bus is not None:
                bi = self.ps.bus_idx.get(exc.bus)
                for k, (buses, gens) in enumerate(self.net.islands):
                    if bi in set(buses.tolist()):
                        island = (k, buses, gens)
            if exc.load_switch and self.net.lv_load == "pst":
                kind = "pst_load_switch"
                msg = (f"bus {exc.bus}: non-conforming load switches model at 0.5 pu and the network solution "
                       f"does not converge; PST stops here too ({ctx})")
            elif island is not None and island[0] > 0:
                kind = "island"
                bn = self.ps.bus_numbers[island[1]]
                msg = (f"the island of buses {', '.join(map(str, bn.tolist()))} with {', '.join(self._names(island[2]))} "
                       f"cannot be simulated: its {exc} ({ctx})")
                info["island_buses"] = [int(b) for b in bn]
            else:
                kind = "network"
                msg = f"{exc} ({ctx})"
        else:
            kind = "state" if "non-finite" in str(exc) else "network"
            msg = f"{exc} ({ctx})"
        stop = RunStopped(kind, self.t, msg, info)
        self._report(self.t, kind, msg, **info)
        self.stopped = stop
        return stop

    def _network(self, topo: Topology, t: float | None = None):
        """The reduced network of ``topo``, its solver state reset on this run's first use."""
        try:
            net = self.ps.network.reduced(topo)
        except SimulationError as exc:
            if t is None:
                raise
            raise self._stop(SimulationError(f"the network after the switching cannot be solved: {exc}")) from None
        if id(net) not in self._used_nets:
            self._used_nets.add(id(net))
            net.reset_solver()
        return net

    def _topo_at(self, t: float) -> Topology:
        """Topology in force at time t given the current one (PST mode stage lookup)."""
        topo = self.topo
        i = self._ev_i
        while i < len(self.events) and self.events[i].t <= t + TIME_TOL:
            topo = apply_event(topo, self.events[i], self.ps.network, self.ps.gen_idx)
            i += 1
        return topo

    def set_inputs(self, u) -> None:
        """Hold input vector u (or a {name: value} mapping) from now on."""
        if isinstance(u, dict):
            u = self.ps.input_vector(u)
        u = np.asarray(u, float)
        if u.shape != (self.ps.n_inputs,):
            raise SettingsError(f"input vector must have {self.ps.n_inputs} entries, got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise SettingsError("input vector contains NaN or inf")
        self.u = u.copy()

    def add_event(self, ev: Event) -> None:
        """Schedule an event at or after the current time (used by the plant process)."""
        if ev.t < self.t - TIME_TOL:
            raise ScenarioError(f"{ev.describe()} is in the past (t = {self.t:g} s)")
        check_event(self.ps.network, ev, self.ps.gen_numbers)
        pending = self.events[self._ev_i:] + [ev]
        pending.sort(key=lambda e: e.t)
        self.events = self.events[: self._ev_i] + pending

    # ---------------------------------------------------------------- integration
    def _step(self, h: float, t_next: float, t_stage2: float | None = None) -> None:
        """One Heun step of length h to t_next. ``t_stage2``: time whose network the corrector
        stage uses (PST mode); None = the network in force at the step start."""
        k = self.kernel
        if k is not None and not (t_stage2 is not None and self._ev_i < len(self.events)
                                  and self.events[self._ev_i].t <= t_stage2):
            if k.step(h):
                self.t = t_next
                self.n_steps += 1
                return
        ps = self.ps
        x0 = self.x
        compat = self.pst_stages
        f0, ev0 = ps.evaluate(x0, self.u, self.net, self.Vn, pss_field=self.pss_prev if compat else None,
                              tol=self.tol, frozen=self.frozen, anchor=self._anchor, slot=0)
        if self.rec is not None:
            self.rec.add(self.t, x0, self.u, ev0, self._line_flows(ev0, self.net), self.net)
        x1 = x0 + h * f0
        net1, frozen1 = self.net, self.frozen
        if t_stage2 is not None and self._ev_i < len(self.events) and self.events[self._ev_i].t <= t_stage2:
            topo1 = self._topo_at(t_stage2)
            net1 = self._network(topo1)
            frozen1 = ps.frozen_mask(topo1.gens_out)
        if net1 is not self.net:
            Vg, anchor1 = self._guess(net1), None
        else:
            Vg, anchor1 = ev0.Vn, ev0
        # PST 4 reads the PSS output of the corrector stage before computing it: zeros
        f1, ev1 = ps.evaluate(x1, self.u, net1, Vg, pss_field=self._zero_pss if compat else None,
                              tol=self.tol, frozen=frozen1, anchor=anchor1, slot=1)
        xn = x0 + (0.5 * h) * (f0 + f1)
        if not math.isfinite(float(np.add.reduce(xn))):   # a NaN or inf anywhere poisons the sum
            raise SimulationError(f"state became non-finite at t = {t_next:.6g} s")
        self.x = xn
        self.pss_prev = ev1.pss_out
        self.Vn = ev1.Vn if net1 is self.net else ev0.Vn
        self._anchor = ev1 if net1 is self.net else ev0
        self.t = t_next
        self.n_steps += 1

    def _guess(self, net) -> np.ndarray:
        Vall = self.net.bus_voltages(self._psi(), self.Vn)
        return Vall[net.nc_bus] if net.n else np.zeros(0, complex)

    def _psi(self):
        from .models.machine import internal_voltage

        return internal_voltage(self.ps.mac, self.ps.view(self.x, "mac"))[4]

    def advance(self, t_end: float) -> None:
        """Integrate from the current time to t_end with the current inputs held."""
        if t_end < self.t - TIME_TOL:
            raise SettingsError(f"cannot advance backwards to {t_end} from {self.t}")
        if self.stopped is not None:
            raise self.stopped
        w0 = time.perf_counter()
        try:
            if self.pst_steps:
                self._advance_pst(t_end)
            else:
                self._advance_uniform(t_end)
        except SimulationError as exc:
            raise self._stop(exc) from None
        finally:
            self.wall += time.perf_counter() - w0

    def _advance_uniform(self, t_end: float) -> None:
        while self.t < t_end - TIME_TOL:
            t_next = min(self.t + self.h, t_end)
            if self._ev_i < len(self.events):
                te = self.events[self._ev_i].t
                if self.t + TIME_TOL < te < t_next - TIME_TOL:
                    t_next = te
            # avoid a sliver step before t_end or an event
            self._step(t_next - self.t, t_next)
            self._apply_events_upto(self.t)
            self._check_after_step()

    def _advance_pst(self, t_end: float) -> None:
        if self._grid is None:
            t_all, tau = [], []
            for t0, h, n in pst_time_grid(self.scenario.pst_steps, max(self.scenario.duration, t_end),
                                          self.max_step):
                pts = t0 + h * np.arange(1, n + 1)
                t_all.extend(pts)
                # PST switches the corrector's network by time: an interval's last step evaluates it at
                # t_k + (nominal step), in floating point, compared with >= to the switching time
                nom = self._nominal_h(t0)
                tau.extend(list(pts[:-1]) + [(t0 + h * (n - 1)) + nom])
            self._grid = np.array(t_all)
            self._tau = np.array(tau)
            self._gi = 0
        while self.t < t_end - TIME_TOL:
            if self._gi >= self._grid.size:
                raise SettingsError("PST step schedule exhausted before the end time")
            t_next = float(self._grid[self._gi])
            if t_next > t_end + TIME_TOL:
                raise SettingsError(f"advance to {t_end} s does not land on the PST step grid")
            self._step(t_next - self.t, t_next, t_stage2=float(self._tau[self._gi]))
            self._gi += 1
            self._apply_events_upto(self.t)
            self._check_after_step()

    def _nominal_h(self, t0: float) -> float:
        h = self.scenario.pst_steps[0][1]
        for ts, hs in self.scenario.pst_steps:
            if ts <= t0 + TIME_TOL:
                h = hs
        return h if self.max_step is None else min(h, self.max_step)

    def finish(self) -> None:
        """Record the final sample (algebraics at the current state)."""
        if self.rec is None:
            return
        pf = self.pss_prev if self.pst_stages else None
        x = self.x.copy()
        _, ev = self.ps.evaluate(x, self.u, self.net, self.Vn, pss_field=pf, tol=self.tol, frozen=self.frozen)
        self.rec.add(self.t, x, self.u, ev, self._line_flows(ev, self.net), self.net)

    def evaluate_now(self) -> Evaluation:
        """Algebraic solution at the current state (no integration). A network solution that fails
        (e.g. PST's load switch at the instant of a fault) stops the run as a step would
        (:class:`plant.errors.RunStopped`)."""
        if self.stopped is not None:
            raise self.stopped
        x = self.x.copy()
        try:
            _, ev = self.ps.evaluate(x, self.u, self.net, self.Vn, tol=self.tol, frozen=self.frozen,
                                     anchor=self._anchor)
        except SimulationError as exc:
            raise self._stop(exc) from None
        return ev

    def network_solution(self) -> tuple[np.ndarray, np.ndarray]:
        """(psi, V_n) at the current state: the internal voltages and retained-node voltages of
        :meth:`evaluate_now`, through the compiled solve when it applies."""
        if self.kernel is not None:
            from .jit import solution_now

            r = solution_now(self.kernel)
            if r is not None:
                return r
        ev = self.evaluate_now()
        return ev.psi, ev.Vn

    def run(self, duration: float | None = None) -> Recorder:
        """Run the scenario to ``duration`` (default: the scenario's) and return the recorder."""
        T = self.scenario.duration if duration is None else check_duration(duration)
        self.advance(T)
        self.finish()
        return self.rec
