"""Plant side of the closed loop, shared by the in-process runner and the plant process: it advances
the simulator, takes PMU readings at every reporting instant, holds the inputs between command
arrivals, and produces the per-area state snapshots.

Both ways of running call exactly this code in the same order, so the lockstep distributed run with
zero latency reproduces ``gridmpc run`` to rounding.

PMU placement of an area: its configuration's (``area_controller.areas.pmu_placement``): a generator
PMU ``G<i>`` at each unit's terminal bus (voltage phasor and the unit's current phasor, reported as
its output P, Q), a bus PMU ``B<b>`` at each bus carrying a tie line or a TCSC branch (voltage, and
P/Q into each of those lines measured there; a TCSC branch's flow includes the TCSC's own current).
"""
from __future__ import annotations

import bisect
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from plant.errors import SettingsError
from plant.simulator import Simulator
from plant.timing import TIME_TOL
from plant.system import PowerSystem
from wams.pmu import PMUConfig, PMUReading
from wams.pmubank import BankReadings, PMUBank


@dataclass
class ControllerPort:
    """What the plant knows of one controller: inputs, the states its estimator reads, its PMUs."""

    name: str
    input_index: np.ndarray        # positions of its inputs in the plant input vector
    input_names: list[str]
    state_cols: np.ndarray         # plant states published in its AreaState
    state_names: list[str]
    gen_index: np.ndarray          # plant machine indices of its units (AreaState.y = speeds - 1)
    pmus: list[PMUConfig]
    u_max: float
    speeds: bool = True            # AreaState.y carries its units' exact speeds (the ideal state only)

    @classmethod
    def from_bundle(cls, ps: PowerSystem, b, u_max: float) -> "ControllerPort":
        pmus = list(b.area.pmus)
        cols = b.snapshot_cols
        return cls(name=b.name, input_index=b.u_index.copy(), input_names=list(b.model.input_names),
                   state_cols=cols, state_names=[ps.state_names[i] for i in cols], gen_index=b.gen_index.copy(),
                   pmus=pmus, u_max=u_max, speeds=b.dse is None)


def frame_of(r: PMUReading, sender: str, seq: int, t_send: float):
    """The bus message (``bus_schemas.PMUFrame``) of a reading."""
    from bus_schemas import PMUFrame

    return PMUFrame(sender=sender, seq=seq, t_meas=r.t, t_send=t_send, pmu_id=r.pmu_id, area=r.area, bus=r.bus,
                    vm=r.vm, va=r.va, freq=r.freq, rocof=r.rocof, line_ids=tuple(r.line_ids), p=r.p, q=r.q,
                    gen_p=r.gen_p, gen_q=r.gen_q, flags=r.flags)


@dataclass(order=True)
class Pending:
    t_apply: float
    order: int
    area: str = field(compare=False)
    u: np.ndarray = field(compare=False)


class PlantDriver:
    """Simulator + PMUs + input schedule."""

    def __init__(self, ps: PowerSystem, scenario, specs: list[ControllerPort], step: float = 0.005,
                 pmu_rate: float = 60.0, seed: int = 1, pmu_noise: float = 0.0):
        """``pmu_noise``: RMS total vector error of every PMU's phasor and flows (seeded; 0.01 = 1 %)."""
        if not (np.isfinite(pmu_noise) and 0.0 <= pmu_noise <= 0.5):
            raise SettingsError(f"pmu_noise must be in [0, 0.5] (RMS TVE), got {pmu_noise!r}")
        self.ps = ps
        self.sim = Simulator(ps, scenario, step=step)
        self.specs = {s.name: s for s in specs}
        self.pmu_dt = 1.0 / pmu_rate
        cfgs = [c for s in specs for c in s.pmus]
        # every PMU in one bank (wams.pmubank); the k-th PMU of an area is seeded seed * 1000 + k
        self.bank = PMUBank(cfgs, f0=ps.case.freq_hz, noise_tve=pmu_noise,
                            seeds=[seed * 1000 + k for s in specs for k in range(len(s.pmus))])
        net = ps.network
        rows, at_from = [], []
        for c in cfgs:
            for a, b in c.lines:
                r = net.line_rows(a, b)
                if not r:
                    raise ValueError(f"PMU {c.pmu_id}: no line {a}-{b}")
                rows.append(r[0])
                at_from.append(net.lf[r[0]] == ps.bus_idx[a])
        # every PMU's lines measured in one gather, PMU after PMU (the bank's order)
        self._flow_rows = np.array(rows, int)
        self._flow_from = np.array(at_from, bool)
        self._pmu_bus = np.array([ps.bus_idx[c.bus] for c in cfgs], int)
        self._pmu_gen = np.array([ps.gen_idx[c.gen] for c in cfgs if c.gen is not None], int)
        # flows on a TCSC branch include the TCSC's current jB (V_m - V_o): its row and measuring end
        tc = ps.case.tables["tcsc"]
        tkey = {(int(r[1]), int(r[2])): k for k, r in enumerate(tc)}
        tkey.update({(int(r[2]), int(r[1])): k for k, r in enumerate(tc)})
        tcsc_of, tcsc_m, tcsc_o = [], [], []
        for c in cfgs:
            for a, b in c.lines:
                if (a, b) in tkey:
                    k = tkey[(a, b)]
                    tcsc_of.append(k)
                    tcsc_m.append(ps.bus_idx[a])
                    tcsc_o.append(ps.bus_idx[b])
                else:
                    tcsc_of.append(-1)
                    tcsc_m.append(0)
                    tcsc_o.append(0)
        self._tcsc_pos = np.flatnonzero(np.array(tcsc_of, int) >= 0)
        self._tcsc_k = np.array(tcsc_of, int)[self._tcsc_pos]
        self._tcsc_m = np.array(tcsc_m, int)[self._tcsc_pos]
        self._tcsc_o = np.array(tcsc_o, int)[self._tcsc_pos]
        self._flow_plans: dict[int, tuple] = {}
        self.pending: list[Pending] = []
        self._order = 0
        self.u = ps.u0.copy()
        self.readings: dict[float, Mapping[str, PMUReading]] = {}   # t -> pmu id -> reading (last second)
        self.truth: list[tuple[float, np.ndarray, np.ndarray]] = []   # (t, angles, speeds) at every reading
        self.applied = 0
        self.clipped = 0
        self._next_pmu = 0
        self._model_lines: frozenset = frozenset()

    # ------------------------------------------------------------------ inputs
    def schedule(self, area: str, t_apply: float, u: np.ndarray) -> None:
        """Apply ``u`` (the area's inputs) from ``t_apply`` on; clipped to the area's bound (counted)."""
        spec = self.specs[area]
        u = np.asarray(u, float)
        if np.any(np.abs(u) > spec.u_max + 1e-12):
            self.clipped += 1
            u = np.clip(u, -spec.u_max, spec.u_max)
        self._order += 1
        bisect.insort(self.pending, Pending(max(t_apply, self.sim.t), self._order, area, u))

    def _apply_due(self) -> bool:
        changed = False
        while self.pending and self.pending[0].t_apply <= self.sim.t + TIME_TOL:
            p = self.pending.pop(0)
            self.u[self.specs[p.area].input_index] = p.u
            self.applied += 1
            changed = True
        if changed:
            self.sim.set_inputs(self.u)
        return changed

    # ------------------------------------------------------------------ time
    def advance(self, t_end: float, collect: bool = True) -> list[PMUReading]:
        """Integrate to t_end: inputs switch at their application times, PMUs read at every
        reporting instant in (t, t_end]. Returns the readings taken (none with ``collect`` False:
        they are in ``readings`` all the same, built only when asked for)."""
        out = []
        self._apply_due()
        while True:
            t_pmu = self._next_pmu * self.pmu_dt
            if t_pmu <= self.sim.t + TIME_TOL and self._next_pmu * self.pmu_dt <= t_end + TIME_TOL:
                frame = self.read()
                if collect:
                    out.extend(frame.values())
                self._next_pmu += 1
                continue
            if self.sim.t >= t_end - TIME_TOL:
                break
            nxt = min(t_end, t_pmu, self.pending[0].t_apply if self.pending else math.inf)
            if nxt > self.sim.t + TIME_TOL:
                self.sim.advance(nxt)
            self._apply_due()
        return out

    @property
    def next_reading_time(self) -> float:
        """Time of the next PMU reading [s]."""
        return self._next_pmu * self.pmu_dt

    def read(self) -> BankReadings:
        """PMU readings at the current instant (the network solution of the current state): every
        PMU in one vectorized call (``wams.pmubank``), a mapping PMU id -> reading."""
        psi, Vn = self.sim.network_solution()
        V = self.sim.net.bus_voltages(psi, Vn)
        x = self.sim.x
        ps = self.ps
        t = self.sim.t
        net = self.sim.net
        entry = self._flow_plans.get(id(net))
        if entry is None or entry[0] is not net:       # one plan per network (reduced networks are cached)
            entry = self._flow_plans[id(net)] = (net, ps.network.flow_plan(net, self._flow_rows, self._flow_from))
        S_all = ps.network.flows_by_plan(entry[1], V)
        if self._tcsc_pos.size:
            tcsc = ps.tcsc
            B = np.minimum(np.maximum(ps.view(x, "tcsc")[0], tcsc.Bmin), tcsc.Bmax)[self._tcsc_k]
            Vm = V[self._tcsc_m]
            S_all[self._tcsc_pos] += Vm * np.conj(1j * B * (Vm - V[self._tcsc_o]))
        S_gen = (V[ps.mac.bus] * np.conj(net.gen_currents(psi, Vn)))[self._pmu_gen]
        out = self.bank.measure(t, V[self._pmu_bus], S_all, S_gen)
        key = round(t, 9)
        self.readings[key] = out
        xm = ps.view(x, "mac")
        self.truth.append((t, xm[0].copy(), xm[1].copy()))
        if next(iter(self.readings)) < t - 1.0:
            for old in [k for k in self.readings if k < t - 1.0]:
                del self.readings[old]
        return out

    def readings_at(self, t: float) -> Mapping[str, PMUReading]:
        return self.readings.get(round(t, 9), {})

    def readings_since(self, t0: float | None, t1: float) -> list[tuple[float, Mapping[str, PMUReading]]]:
        """(stamp, readings) of the reporting instants in (t0, t1] (all kept ones for t0 None), in order."""
        lo = -math.inf if t0 is None else round(t0, 9) + 1e-12
        return [(k, self.readings[k]) for k in sorted(self.readings) if lo < k <= round(t1, 9) + 1e-12]

    # ------------------------------------------------------------------ topology
    def model_lines_out(self) -> frozenset:
        """Line rows out of service (both ends, or one end open) in the grid the controllers' models
        should be for: the current topology's, held at the last fault-free one while a fault is on
        (a fault is a transient; the models wait for the grid it leaves)."""
        topo = self.sim.topo
        if not (topo.faults or topo.stub_faults):
            self._model_lines = frozenset(topo.lines_out) | frozenset(r for r, _e in topo.open_ends)
        return self._model_lines

    def gens_out(self) -> frozenset:
        """Numbers of the generators out of the controllers' grid: tripped so far, or on an island
        apart from the main one (the largest, by buses), as a radial trip leaves a unit (52-68: G16
        alone on bus 68, without load). Neither is in the models (they hold the intact grid and
        :meth:`PowerSystem.after` builds none for an islanded topology), and a model that still
        ties an islanded unit to the grid made coord2 lose G2-G9 at 2.05 s on 52-68, where the
        PSSs alone hold to 7.3 s. Held at the last fault-free topology while a fault is on, as
        :meth:`model_lines_out` is."""
        topo = self.sim.topo
        if not (topo.faults or topo.stub_faults):
            apart = [g for _buses, gens in self.sim.net.islands[1:] for g in gens.tolist()]
            self._gens_out = frozenset(int(self.ps.gen_numbers[g]) for g in (*topo.gens_out, *apart))
        return getattr(self, "_gens_out", frozenset())

    @staticmethod
    def gen_ids(numbers) -> tuple[str, ...]:
        """Generator numbers as AreaState.gens_out ids ("G<number>"), sorted."""
        return tuple(f"G{g}" for g in sorted(numbers))

    @staticmethod
    def gen_numbers(ids) -> frozenset:
        return frozenset(int(i[1:]) for i in ids)

    @staticmethod
    def line_ids(rows) -> tuple[str, ...]:
        """Line rows as AreaState.lines_out ids ("L<row + 1>"), sorted."""
        return tuple(f"L{r + 1}" for r in sorted(rows))

    @staticmethod
    def line_rows(ids, n_lines: int) -> frozenset:
        """AreaState.lines_out ids back to line rows; ValueError for a row the case does not have."""
        rows = frozenset(int(i[1:]) - 1 for i in ids)
        bad = sorted(r + 1 for r in rows if not 0 <= r < n_lines)
        if bad:
            raise ValueError(f"lines_out names rows {bad} the case's line table (of {n_lines}) does not have")
        return rows

    # ------------------------------------------------------------------ snapshots
    def area_state(self, area: str) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of an area's AreaState: the plant states its controller may not estimate itself (all
        its estimator reads with the ideal state; with the own state estimated from PMUs only what no
        own PMU sees, usually nothing), and with the ideal state its units' speed deviations [pu]
        (else empty)."""
        spec = self.specs[area]
        x = self.sim.x
        y = self.ps.view(x, "mac")[1, spec.gen_index] - 1.0 if spec.speeds else np.zeros(0)
        return x[spec.state_cols].copy(), y
