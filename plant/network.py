"""Algebraic network: admittance matrices, Kron reduction, the non-conforming load solution.

Conventions (PST's; plant/README.md, Conventions): a machine is a voltage psi behind its Norton
admittance y_g = 1/(ra + j x''d) (system base); generator currents I_g flow out of the machine into
the network; non-conforming load currents I_nc are injections into the network (negative for a
load). Retained nodes (n) are the buses in the load table plus TCSC buses; every other bus is
eliminated (e). With V = bus voltages, the reduced equations are

    I_g  = Y11 psi + Y12 V_n,           I_nc(V_n) = Y21 psi + Y22 V_n,
    V    = R1 psi + R2 V_n              (all buses, case order).

A :class:`Topology` says how the network differs from the case (faults, open lines, tripped units,
load steps); :class:`NetworkModel` builds and caches one :class:`ReducedNetwork` per topology.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .case import Case, col_index
from .errors import ConvergenceError, NetworkSolutionError, SimulationError
from .models.load import LV_LOAD_MODELS, low_voltage_admittance, nc_current, nc_jacobian_blocks
from .models.load import LV_SWITCH as LV_THRESHOLD  # pu: at or below it a load is an admittance
_max, _min = np.maximum.reduce, np.minimum.reduce   # the ufunc reductions, without ndarray.max's wrapper


def bus_index_map(case: Case) -> dict[int, int]:
    """External bus number -> 0-based row of the bus table."""
    return {int(b): i for i, b in enumerate(case.bus_numbers)}


def branch_admittances(line: np.ndarray, idx: dict[int, int]):
    """Two-port admittances of every line row (PST y_sparse convention).

    Returns from/to bus indices and Y_ff, Y_ft, Y_tf, Y_tt with I_f = Y_ff V_f + Y_ft V_t and
    I_t = Y_tf V_f + Y_tt V_t (currents into the line). The from side carries the complex ratio
    c = (1/a) exp(-j phi), a = tap (1 if tap = 0). Rows with status 0 get zero admittances.
    """
    f = np.array([idx[int(b)] for b in line[:, 0]], dtype=int)
    t = np.array([idx[int(b)] for b in line[:, 1]], dtype=int)
    R, X, B, tap, ph = line[:, 2], line[:, 3], line[:, 4], line[:, 5], line[:, 6]
    on = line[:, 7] if line.shape[1] > 7 else 1.0      # status: an out-of-service line admits nothing
    y = on / (R + 1j * X)
    a = np.where(tap == 0, 1.0, tap)
    c = np.exp(-1j * np.radians(ph)) / a
    ych = on * 1j * B / 2
    yff = (y + ych) * np.abs(c) ** 2
    yft = -y * c
    ytf = -y * np.conj(c)
    ytt = y + ych
    return f, t, yff, yft, ytf, ytt


def stamp_branches(M: np.ndarray, f, t, yff, yft, ytf, ytt) -> None:
    """Add two-port branch admittances (as :func:`branch_admittances` gives them) between nodes
    ``f`` and ``t`` of the nodal matrix ``M``, in place (repeated nodes add up)."""
    np.add.at(M, (f, f), yff)
    np.add.at(M, (f, t), yft)
    np.add.at(M, (t, f), ytf)
    np.add.at(M, (t, t), ytt)


def kron_reduce(M: np.ndarray, keep, elim) -> np.ndarray:
    """Kron reduction of the nodal matrix ``M`` onto the nodes ``keep``, eliminating ``elim``
    (nodes without injections): ``M_kk - M_ke M_ee^-1 M_ek``. LinAlgError if ``M_ee`` is singular."""
    Mkk = M[np.ix_(keep, keep)]
    if len(elim) == 0:
        return Mkk
    return Mkk - M[np.ix_(keep, elim)] @ np.linalg.solve(M[np.ix_(elim, elim)], M[np.ix_(elim, keep)])


@dataclass(frozen=True)
class Topology:
    """Switching state relative to the case (hashable: the cache key of reduced networks).

    lines_out   line rows out of service (both ends open)
    open_ends   (line row, bus index of the opened end): the line hangs on its other end only
    faults      (bus index, fault reactance x_f [pu]) shunts -j/x_f on buses
    stub_faults (line row, x_f) fault left on the dead end of an open-ended line (PST near-end clearing)
    gens_out    machine indices disconnected from the network
    load_delta  (bus index, dP, dQ [pu]) load changes, split like the bus's load model
    """

    lines_out: frozenset = frozenset()
    open_ends: frozenset = frozenset()
    faults: frozenset = frozenset()
    stub_faults: frozenset = frozenset()
    gens_out: frozenset = frozenset()
    load_delta: tuple = ()


@dataclass
class ReducedNetwork:
    """Reduced network for one topology, with its non-conforming load data and Newton cache."""

    Y11: np.ndarray
    Y12: np.ndarray
    Y21: np.ndarray
    Y22: np.ndarray
    R1: np.ndarray
    R2: np.ndarray
    nc_bus: np.ndarray      # bus index of each retained node
    SP: np.ndarray          # constant-power load [pu], complex, per retained node
    SI: np.ndarray          # constant-current load at 1 pu voltage: S_I / |V0| [pu]
    Ylv: np.ndarray         # admittance used below LV_THRESHOLD [pu]
    tcsc_f: np.ndarray      # retained-node index of each TCSC's from / to bus
    tcsc_t: np.ndarray
    dead_bus: np.ndarray    # boolean per bus: isolated, voltage 0
    nb: int                 # number of real buses; R1/R2 rows beyond nb are open-line stubs
    line_f: np.ndarray      # node of each line row's from / to end in this topology (stub if open)
    line_t: np.ndarray
    line_on: np.ndarray     # line row in service (at least one end closed)
    bus_numbers: np.ndarray | None = None   # external number of each bus (messages)
    lv_load: str = "pst"    # low-voltage load rule of Ylv (see plant.models.load)
    islands: tuple = ()     # energised islands: (bus indices, machine indices) each, largest first
    deenergised: np.ndarray | None = None   # buses of islands without generation (voltage 0)
    ref_w: np.ndarray | None = None   # weights of the machine angles in the solver's frame (None: mean)
    _Jinv: np.ndarray | None = field(default=None, repr=False)
    _J_lv: np.ndarray | None = field(default=None, repr=False)
    _J_B: np.ndarray | None = field(default=None, repr=False)
    _J_lv_any: bool = field(default=False, repr=False)
    _Tpat: np.ndarray | None = field(default=None, repr=False)
    last_c: np.ndarray | None = field(default=None, repr=False)   # Y21 psi of the latest solve
    _pred_err: dict = field(default_factory=dict, repr=False)     # slot -> last prediction error
    chord_rate: float = 0.1   # rebuild the chord Jacobian when an iteration shrinks the mismatch less
    stats: dict = field(default_factory=lambda: {"solves": 0, "iterations": 0, "jacobians": 0})

    @property
    def n(self) -> int:
        return self.Y22.shape[0]

    def __post_init__(self):
        n = self.n
        self._mSI = -np.conj(self.SI)
        self._mSP = -np.conj(self.SP)
        self._has_P = bool(np.any(self.SP != 0))
        self._mYlv = -np.conj(self.Ylv)
        # interleaved ordering (Re V1, Im V1, Re V2, ...) so that complex arrays view as real vectors
        self._perm = np.empty(2 * n, int)
        self._perm[0::2] = np.arange(n)
        self._perm[1::2] = np.arange(n) + n


    def _effective_Y22(self, B):
        """Y22 with the TCSC series susceptances jB added between their nodes."""
        if not B.size:
            return self.Y22
        if self._Tpat is None:
            n, k = self.n, B.size
            T = np.zeros((k, n, n), complex)
            for i, (f, t) in enumerate(zip(self.tcsc_f, self.tcsc_t)):
                T[i, f, f] += 1j
                T[i, t, t] += 1j
                T[i, f, t] -= 1j
                T[i, t, f] -= 1j
            self._Tpat = T
        if B.size == 1:
            return self.Y22 + float(B[0]) * self._Tpat[0]
        return self.Y22 + np.tensordot(B, self._Tpat, axes=1)

    def _mismatch(self, V, c_psi, Y):
        """F(V) = Y21 psi + Y22_eff V - I_nc(V) per retained node; and the low-voltage mask (None
        when every node is above the 0.5 pu threshold)."""
        F = c_psi + Y @ V
        Vm = np.abs(V)
        if _min(Vm) <= LV_THRESHOLD:
            lv = Vm <= LV_THRESHOLD
            F -= nc_current(V, self.SP, self.SI, self.Ylv, lv)
            return F, lv
        F -= V * (self._mSI / Vm)
        if self._has_P:
            F -= self._mSP / np.conj(V)
        return F, None

    def _jacobian(self, V, Y, lv):
        """Real Jacobian dF/d[Vr; Vi] (2n x 2n), block ordering."""
        n = self.n
        J = np.empty((2 * n, 2 * n))
        J[:n, :n] = Y.real
        J[:n, n:] = -Y.imag
        J[n:, :n] = Y.imag
        J[n:, n:] = Y.real
        d11, d12, d21, d22 = nc_jacobian_blocks(V, self.SP, self.SI, self.Ylv,
                                                np.zeros(n, bool) if lv is None else lv)
        k = np.arange(n)
        J[k, k] -= d11
        J[k, n + k] -= d12
        J[n + k, k] -= d21
        J[n + k, n + k] -= d22
        return J

    def nodes_of(self, buses: np.ndarray) -> np.ndarray:
        """Retained-node index of each bus index in ``buses`` (-1 where the bus is not a node)."""
        key = tuple(int(b) for b in buses)
        cache = self.__dict__.setdefault("_nodes_of", {})
        if key not in cache:
            pos = {int(b): k for k, b in enumerate(self.nc_bus)}
            cache[key] = np.array([pos.get(b, -1) for b in key], int)
        return cache[key]

    def solve(self, psi: np.ndarray, B: np.ndarray, V0: np.ndarray, tol: float = 1e-9,
              max_iter: int = 40, ref: float = 0.0, anchor=None, slot: int | None = None,
              shunt: np.ndarray | None = None, inj: np.ndarray | None = None) -> np.ndarray:
        """Retained-node voltages V_n for internal voltages psi, TCSC susceptances B [pu] and
        ``shunt``, admittances [pu] added at the retained nodes (SVCs, load modulation, motors' stator
        admittances; None: none), and ``inj``, currents [pu] injected at them by sources behind those
        admittances (motors: y v'), which join Y21 psi (and its linear prediction).

        Chord Newton in a frame rotated by ``ref`` [rad] (pass the mean machine angle: the loads are
        rotation-equivariant, so a Jacobian kept from earlier calls stays accurate while the whole
        system drifts in angle). Start: V0; or, with ``anchor = (Y21 psi_a, V_a)`` an earlier solution
        of this network (network frame), the linear prediction V_a - J^-1 Y21 (psi - psi_a), which is
        30-80 times closer at a 5 ms step. ``slot`` names a sequence of such solves (the integrator's
        stage): the prediction's error in the previous solve of the slot, mostly the chord
        Jacobian's, is added to the next one's start (it changes slowly from step to step), which
        saves a third to two fifths of the iterations. The Jacobian is rebuilt when the low-voltage pattern
        changes, the TCSC susceptance moved by more than 0.05 pu, or convergence slows.
        Converged when the largest current mismatch is <= tol [pu]. Raises ConvergenceError.
        """
        n = self.n
        self.stats["solves"] += 1
        if n == 0:
            self.last_c = np.zeros(0, complex)
            return np.zeros(0, complex)
        rot = complex(math.cos(ref), -math.sin(ref))
        c_net = self.Y21 @ psi
        if inj is not None:
            c_net = c_net - inj
        self.last_c = c_net
        c_psi = c_net * rot
        Y = self._effective_Y22(B)
        if shunt is not None:
            Y = Y + np.diag(shunt)
        V_pred = None
        if anchor is not None and self._Jinv is not None and anchor[1].shape == (n,):
            V = V_pred = anchor[1] * rot - (self._Jinv @ ((c_net - anchor[0]) * rot).view(np.float64)).view(np.complex128)
            corr = self._pred_err.get(slot)
            if corr is not None:
                V = V_pred + corr * rot
        else:
            V = V0 * rot
        F, lv = self._mismatch(V, c_psi, Y)
        err = float(_max(np.abs(F)))
        if not math.isfinite(err):
            raise SimulationError("non-finite network mismatch (internal voltages contain NaN/inf)")
        it = 0
        b_moved = None
        lv0, flipped = lv, None
        while err > tol:
            if b_moved is None:   # the TCSC moved far from where the Jacobian was taken (once per solve)
                b_moved = bool(B.size) and self._J_B is not None and float(_max(np.abs(B - self._J_B))) > 0.05
            if (self._Jinv is None or b_moved or (lv is not None) != self._J_lv_any
                    or (lv is not None and not np.array_equal(lv, self._J_lv))):
                self._refresh(V, Y, B, lv)
                b_moved = False
            V = V - (self._Jinv @ F.view(np.float64)).view(np.complex128)
            it += 1
            F, lv = self._mismatch(V, c_psi, Y)
            if lv is not None or lv0 is not None:     # which loads crossed the 0.5 pu switch
                a = np.zeros(n, bool) if lv0 is None else lv0
                b = np.zeros(n, bool) if lv is None else lv
                flipped = (a != b) if flipped is None else (flipped | (a != b))
                lv0 = lv
            new_err = float(_max(np.abs(F)))
            if not math.isfinite(new_err):
                raise self._failure("diverged (non-finite voltages)", F, flipped)
            if new_err > self.chord_rate * err:
                self._Jinv = None  # slow: rebuild the Jacobian at the current iterate
            err = new_err
            if it >= max_iter:
                # a tolerance below the round-off of this network's currents (linearization's 1e-13
                # on a large or heavily loaded case) is met as far as it can be: accept the floor
                if err <= 1e-14 * max(1.0, float(_max(np.abs(c_psi)))) * math.sqrt(n):
                    break
                raise self._failure(f"did not converge in {max_iter} iterations (max current mismatch "
                                    f"{err:.3e} pu)", F, flipped)
        self.stats["iterations"] += it
        V = V * rot.conjugate()
        if slot is not None:
            if V_pred is None:
                self._pred_err.pop(slot, None)
            else:
                self._pred_err[slot] = V - V_pred * rot.conjugate()
        return V

    def _failure(self, what: str, F, flipped) -> NetworkSolutionError:
        """The error of a failed solve: the worst bus (of those whose load crossed the 0.5 pu switch,
        if any did), by current mismatch."""
        aF = np.abs(F)
        aF = np.where(np.isfinite(aF), aF, np.inf)
        switch = flipped is not None and bool(np.any(flipped))
        k = int(np.argmax(np.where(flipped, aF, -1.0))) if switch else int(np.argmax(aF))
        b = int(self.nc_bus[k])
        bus = int(self.bus_numbers[b]) if self.bus_numbers is not None else b + 1
        msg = f"network solution {what}; worst bus {bus}"
        if switch:
            msg += " (its non-conforming load switches model at 0.5 pu during the iterations)"
        return NetworkSolutionError(msg, bus=bus, mismatch=float(aF[k]), load_switch=switch)

    def reset_solver(self) -> None:
        """Forget the chord Jacobian and the prediction errors (a run starting on this network then
        does not depend on what was solved on it before)."""
        self._Jinv = None
        self._J_lv, self._J_lv_any, self._J_B = None, False, None
        self._pred_err.clear()

    def _refresh(self, V, Y, B, lv):
        J = self._jacobian(V, Y, lv)
        p = self._perm
        # the interleaved ordering of the inverse is the one the complex arrays view as real vectors
        self._Jinv = np.linalg.inv(J[np.ix_(p, p)])
        self._J_lv = None if lv is None else lv.copy()
        self._J_lv_any = lv is not None
        self._J_B = B.copy()
        self.stats["jacobians"] += 1

    def gen_currents(self, psi: np.ndarray, Vn: np.ndarray) -> np.ndarray:
        """Machine output currents I_g [pu, system base], network frame."""
        return self.Y11 @ psi + self.Y12 @ Vn

    def bus_voltages(self, psi: np.ndarray, Vn: np.ndarray) -> np.ndarray:
        """All node voltages [pu]: buses in case order (0 on isolated buses), then open-line stubs."""
        return self.R1 @ psi + self.R2 @ Vn


class NetworkModel:
    """Network data of a case at an operating point; builds ReducedNetwork per Topology (cached).

    Parameters
    ----------
    case : the case; V0 : load-flow bus voltages (complex, case order)
    y_gen : Norton admittance of each machine (system base); gen_bus : bus index of each machine
    pst_compat : open lines as PST does (X = 1e7, the line charging stays connected at both ends)
    S_motor : power [pu] the induction motors take at each bus at the load flow, out of its load
    Sg0 : load-flow generation Pg + jQg per bus [pu]; at buses without a machine it is kept, as PST's
          red_ybus keeps it, as a negative constant-impedance load -conj(Sg0)/|V0|^2 (a swing bus
          without a machine, a bus feeding scheduled power into the network), so that the dynamic
          network carries the load flow's injections and a run starts at rest
    lv_load : non-conforming loads at or below 0.5 pu, ``"pst"`` or ``"continuous"``
        (:mod:`plant.models.load`)
    """

    def __init__(self, case: Case, V0: np.ndarray, y_gen: np.ndarray, gen_bus: np.ndarray,
                 pst_compat: bool = False, Sg0: np.ndarray | None = None, lv_load: str = "pst",
                 S_motor: np.ndarray | None = None):
        if lv_load not in LV_LOAD_MODELS:
            raise SimulationError(f"lv_load must be one of {', '.join(LV_LOAD_MODELS)}, got {lv_load!r}")
        self.case = case
        self.pst_compat = pst_compat
        self.lv_load = lv_load
        self.idx = bus_index_map(case)
        self.nb = case.n("bus")
        self.V0 = V0
        self.y_gen = y_gen
        self.gen_bus = gen_bus
        bus = case.tables["bus"]
        self.Pl = bus[:, col_index("bus", "Pl")].copy()
        self.Ql = bus[:, col_index("bus", "Ql")].copy()
        if S_motor is not None:   # the motors' share of the bus loads is theirs (PST mac_ind)
            self.Pl -= S_motor.real
            self.Ql -= S_motor.imag
        self.shunt = bus[:, col_index("bus", "Gsh")] + 1j * bus[:, col_index("bus", "Bsh")]
        self.netgen = np.zeros(self.nb, complex)   # generation kept as negative load (no machine)
        if Sg0 is not None:
            no_mac = np.ones(self.nb, bool)
            no_mac[np.asarray(gen_bus, int)] = False
            self.netgen[no_mac] = np.asarray(Sg0, complex)[no_mac]
        line = case.tables["line"]
        self.line = line
        self.lf, self.lt, self.yff, self.yft, self.ytf, self.ytt = branch_admittances(line, self.idx)
        load = case.tables["load"]
        self.frac = np.zeros((self.nb, 4))  # fP, fQ, fIP, fIQ per bus
        for row in load:
            self.frac[self.idx[int(row[0])]] = row[1:5]
        tcsc = case.tables["tcsc"]
        self.tcsc_f = np.array([self.idx[int(b)] for b in tcsc[:, 1]], dtype=int)
        self.tcsc_t = np.array([self.idx[int(b)] for b in tcsc[:, 2]], dtype=int)
        ret = set(self.idx[int(b)] for b in load[:, 0]) | set(self.tcsc_f.tolist()) | set(self.tcsc_t.tolist())
        for t in ("svc", "lmod", "motor"):   # controlled shunts and motors are network nodes too
            if t in case.tables:
                ret |= set(self.idx[int(b)] for b in case.tables[t][:, 1])
        self.retained = np.array(sorted(ret), dtype=int)
        self._cache: dict[Topology, ReducedNetwork] = {}

    def line_rows(self, a: int, b: int) -> list[int]:
        """Rows of all circuits between external buses a and b (either direction)."""
        return [i for i, r in enumerate(self.line) if {int(r[0]), int(r[1])} == {a, b}]

    def reduced(self, topo: Topology) -> ReducedNetwork:
        net = self._cache.get(topo)
        if net is None:
            net = self._build(topo)
            self._cache[topo] = net
        return net

    def _build(self, topo: Topology) -> ReducedNetwork:
        nb = self.nb
        ng = self.y_gen.size
        V0m2 = np.abs(self.V0) ** 2
        # loads per bus, after load steps
        Pl, Ql = self.Pl.copy(), self.Ql.copy()
        for b, dP, dQ in topo.load_delta:
            Pl[b] += dP
            Ql[b] += dQ
        fP, fQ, fIP, fIQ = self.frac.T
        yL = (Pl * (1 - fP - fIP) - 1j * Ql * (1 - fQ - fIQ) - np.conj(self.netgen)) / V0m2
        # branches; extra nodes for open-ended lines (index nb, nb+1, ...)
        on = np.ones(self.line.shape[0], bool)
        on[list(topo.lines_out)] = False
        f, t = self.lf.copy(), self.lt.copy()
        extra = 0
        stub_of: dict[int, int] = {}
        for row, end in sorted(topo.open_ends):
            if not on[row]:
                continue
            node = nb + extra
            extra += 1
            stub_of[row] = node
            if f[row] == end:
                f[row] = node
            elif t[row] == end:
                t[row] = node
            else:
                raise SimulationError(f"line row {row + 1} has no end at bus index {end}")
        N = nb + extra
        M = np.zeros((N, N), complex)
        sel = np.flatnonzero(on)
        stamp_branches(M, f[sel], t[sel], self.yff[sel], self.yft[sel], self.ytf[sel], self.ytt[sel])
        if self.pst_compat:
            # PST opens a line by setting X = 1e7: its charging stays connected at both ends
            gone = sorted(set(np.flatnonzero(~on).tolist()) | set(stub_of))
            if gone:
                ln = self.line[gone].copy()
                ln[:, 3] = 1e7
                stamp_branches(M, self.lf[gone], self.lt[gone], *branch_admittances(ln, self.idx)[2:])
            # a tripped line that had been opened at one end keeps the charging of PST's copy too
            for row, end in sorted(topo.open_ends):
                if on[row]:
                    continue
                ln = self.line[[row]].copy()
                ln[:, 3] = 1e7
                ln[:, 6] = 0.0
                _, _, c_ff, _, _, c_tt = branch_admittances(ln, self.idx)
                if self.lf[row] == end:
                    M[self.lt[row], self.lt[row]] += c_tt[0]
                else:
                    M[self.lf[row], self.lf[row]] += c_ff[0]
            # and the copy from the fault node to the far end drops the phase shift
            for row, node in stub_of.items():
                ln = self.line[[row]].copy()
                ln[:, 6] = 0.0
                _, _, c_ff, c_ft, c_tf, c_tt = branch_admittances(ln, self.idx)
                a, b = f[row], t[row]
                M[a, a] += c_ff[0]
                M[a, b] += c_ft[0]
                M[b, a] += c_tf[0]
                M[b, b] += c_tt[0]
                M[f[row], f[row]] -= self.yff[row]
                M[f[row], t[row]] -= self.yft[row]
                M[t[row], f[row]] -= self.ytf[row]
                M[t[row], t[row]] -= self.ytt[row]
        from .powerflow import add_eqbranches

        add_eqbranches(M, self.case, self.idx)
        d = np.arange(nb)
        M[d, d] += self.shunt + yL
        for b, xf in topo.faults:
            M[b, b] += -1j / max(xf, 1e-7)
        for row, xf in topo.stub_faults:
            if row in stub_of:
                k = stub_of[row]
                M[k, k] += -1j / max(xf, 1e-7)
        yg = self.y_gen.copy()
        yg[list(topo.gens_out)] = 0.0
        np.add.at(M, (self.gen_bus, self.gen_bus), yg)
        G = np.zeros((N, ng), complex)
        G[self.gen_bus, np.arange(ng)] = yg
        # isolated nodes carry no equation: voltage 0
        offdiag = np.abs(M).sum(axis=1) - np.abs(np.diag(M))
        dead = (offdiag < 1e-12) & (np.abs(np.diag(M)) < 1e-12)
        dead |= (offdiag < 1e-12) & ~np.isin(np.arange(N), self.gen_bus)
        # islands: connected by lines in service at both ends; one without generation is de-energised
        comp, islands, no_source, ref_w = self._islands(N, f, t, on, stub_of, topo.gens_out)
        dead |= no_source
        ret = np.array([b for b in self.retained if not dead[b]], dtype=int)
        is_ret = np.zeros(N, bool)
        is_ret[ret] = True
        elim = np.flatnonzero(~is_ret & ~dead)
        Mee = M[np.ix_(elim, elim)]
        Men = M[np.ix_(elim, ret)]
        Mne = M[np.ix_(ret, elim)]
        Mnn = M[np.ix_(ret, ret)]
        try:
            X = np.linalg.solve(Mee, np.hstack([G[elim], Men]))
        except np.linalg.LinAlgError:
            raise SimulationError("network is singular for this topology (an island without a source?)") from None
        R1e, R2e = X[:, :ng], -X[:, ng:]
        R1 = np.zeros((N, ng), complex)
        R2 = np.zeros((N, ret.size), complex)
        R1[elim] = R1e
        R2[elim] = R2e
        R2[ret, np.arange(ret.size)] = 1.0
        Y22 = Mnn + Mne @ R2e
        Y21 = Mne @ R1e - G[ret]
        # I_g = yg (psi - V_term)
        Y11 = np.diag(yg) - yg[:, None] * R1[self.gen_bus]
        Y12 = -yg[:, None] * R2[self.gen_bus]
        # non-conforming load data at the retained nodes
        Pr, Qr = Pl[ret], Ql[ret]
        SP = Pr * fP[ret] + 1j * Qr * fQ[ret]
        Scc = Pr * fIP[ret] + 1j * Qr * fIQ[ret]
        V0r = np.abs(self.V0[ret])
        SI = Scc / V0r
        Ylv = low_voltage_admittance(SP, SI, V0r, self.lv_load)
        pos = {int(b): k for k, b in enumerate(ret)}
        tf = np.array([pos.get(int(b), -1) for b in self.tcsc_f], dtype=int)
        tt = np.array([pos.get(int(b), -1) for b in self.tcsc_t], dtype=int)
        if np.any(tf < 0) or np.any(tt < 0):
            raise SimulationError("a TCSC bus is isolated in this topology")
        return ReducedNetwork(Y11=Y11, Y12=Y12, Y21=Y21, Y22=Y22, R1=R1, R2=R2, nc_bus=ret,
                              SP=SP, SI=SI, Ylv=Ylv, tcsc_f=tf, tcsc_t=tt, dead_bus=dead[:nb], nb=nb,
                              line_f=f, line_t=t, line_on=on, bus_numbers=self.case.bus_numbers,
                              lv_load=self.lv_load, islands=islands,
                              deenergised=np.flatnonzero(no_source[:nb]), ref_w=ref_w)

    def _islands(self, N, f, t, on, stub_of, gens_out):
        """Connected components of the nodes (buses, then open-line stubs) over the lines in service
        (an open-ended line joins its closed end to its stub) and the equivalent branches.
        Returns (component of each node, energised islands as (bus indices, machine indices) largest
        first, mask of the nodes of components without an in-service machine, the machine-angle
        weights of the solver frame: None for one island, else the mean over the island with the most
        retained nodes)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        sel = np.flatnonzero(on)
        a, b = [f[sel]], [t[sel]]
        eq = self.case.tables.get("eqbranch")
        if eq is not None and eq.shape[0]:
            a.append(np.array([self.idx[int(x)] for x in eq[:, 0]], int))
            b.append(np.array([self.idx[int(x)] for x in eq[:, 1]], int))
        a, b = np.concatenate(a), np.concatenate(b)
        G = coo_matrix((np.ones(a.size), (a, b)), shape=(N, N))
        _, comp = connected_components(G, directed=False)
        ng = self.gen_bus.size
        live = np.setdiff1d(np.arange(ng), np.fromiter(gens_out, int, len(gens_out)))
        src = np.zeros(comp.max() + 1, bool)
        src[comp[self.gen_bus[live]]] = True
        no_source = ~src[comp]
        islands = []
        for c in np.flatnonzero(src):
            buses = np.flatnonzero(comp[: self.nb] == c)
            gens = live[comp[self.gen_bus[live]] == c]
            islands.append((buses, gens))
        islands.sort(key=lambda isl: -isl[0].size)
        ref_w = None
        if len(islands) > 1:
            n_ret = [np.isin(self.retained, isl[0]).sum() for isl in islands]
            gens = islands[int(np.argmax(n_ret))][1]
            ref_w = np.zeros(ng)
            ref_w[gens] = 1.0 / gens.size
        return comp, islands, no_source, ref_w

    def flow_plan(self, net: ReducedNetwork, rows: np.ndarray, at_from: np.ndarray):
        """What :meth:`flows_by_plan` needs for ``rows`` measured at their from (or to) ends in ``net``:
        the measuring and far nodes, the two-port admittances seen from the measuring end, and 0/1
        for rows out of service or open at the measuring end."""
        f, t = net.line_f[rows], net.line_t[rows]
        m_node = np.where(at_from, f, t)
        o_node = np.where(at_from, t, f)
        y_self = np.where(at_from, self.yff[rows], self.ytt[rows])
        y_mut = np.where(at_from, self.yft[rows], self.ytf[rows])
        end_bus = np.where(at_from, self.lf[rows], self.lt[rows])
        ok = (net.line_on[rows] & (m_node == end_bus)).astype(float)
        return m_node, o_node, y_self, y_mut, ok

    @staticmethod
    def flows_by_plan(plan, Vnode: np.ndarray) -> np.ndarray:
        """S = V conj(I) [pu] entering each planned line at its measuring end (0 where out)."""
        m_node, o_node, y_self, y_mut, ok = plan
        Vm = Vnode[m_node]
        return Vm * np.conj(y_self * Vm + y_mut * Vnode[o_node]) * ok

    def solution_flow_plan(self, net: ReducedNetwork, rows: np.ndarray, at_from: np.ndarray):
        """:meth:`flow_plan` for flows straight from a network solution (psi, V_n): the rows of R1
        and R2 giving the measuring nodes' voltages, then the far nodes', instead of the node numbers."""
        m_node, o_node, y_self, y_mut, ok = self.flow_plan(net, rows, at_from)
        nodes = np.concatenate((m_node, o_node))
        return (np.ascontiguousarray(net.R1[nodes]), np.ascontiguousarray(net.R2[nodes]), y_self, y_mut, ok)

    @staticmethod
    def flows_from_solution(plan, psi: np.ndarray, Vn: np.ndarray) -> np.ndarray:
        """:meth:`flows_by_plan` from the network solution (internal voltages psi, retained-node
        voltages V_n) and a :meth:`solution_flow_plan`: only the lines' end voltages are formed."""
        R1, R2, y_self, y_mut, ok = plan
        Vmo = R1 @ psi + R2 @ Vn
        k = y_self.size
        Vm = Vmo[:k]
        return Vm * np.conj(y_self * Vm + y_mut * Vmo[k:]) * ok

    def line_flows(self, net: ReducedNetwork, Vnode: np.ndarray, rows: np.ndarray, at_from: np.ndarray):
        """Complex power S = V conj(I) [pu] entering line ``rows`` at their from (or to) end.

        ``Vnode`` = net.bus_voltages(...). Rows out of service, or open at the measuring end, give 0.
        """
        return self.flows_by_plan(self.flow_plan(net, rows, at_from), Vnode)
