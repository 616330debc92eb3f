"""Newton-Raphson power flow (polar form), PST's ``loadflow`` (PST 3.0, as s_simu calls it).

Loads are constant power in the power flow; generator (type 2) buses hold V at its set point and
inject their scheduled Pg; the swing bus (type 1) holds V and angle. What PST's loadflow adds, and
the archive's files rely on:

* generator reactive limits (bus columns ``Qg_max``/``Qg_min``; 0 means none, as in PST): after each
  iteration a PV bus whose Qg went beyond a limit becomes a PQ bus at that limit, for good
  (PST chq_lim); its reported Qg is the limit;
* voltage limits (bus ``Vmax``/``Vmin``, 0: 1.5 / 0.5 pu): every iterate's magnitudes are clamped to
  them, so a bus that ends on a limit does not converge;
* tap-changing transformers (line ``tap_max``/``tap_min``/``tap_step``, tap_max 0: fixed): after each
  solution, a line whose *to* bus is at or beyond a voltage limit has its tap moved (PST lftap: a
  step of ``tap_step`` or the relative voltage error rounded to steps, within [tap_min, tap_max];
  the tap is on the from side, so a lower tap raises the to-bus voltage) and the flow is solved
  again, at most 10 times. The solved taps are returned (the dynamic network uses them, as PST's
  s_simu takes loadflow's line table).

Convergence: max |ΔP| + max |ΔQ| (PST's measure) below ``tol`` (1e-10; PST uses 1e-8) within
``max_iter`` Newton iterations; a solution that only reaches PST's 1e-8 is accepted. All
quantities per unit on the system base; angles in radians inside, degrees in the bus table.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from .case import Case, col_index
from .errors import ConvergenceError
from .network import branch_admittances, bus_index_map, stamp_branches

log = logging.getLogger(__name__)
PST_TOL = 1e-8          # PST's loadflow tolerance (s_simu)
TAP_ITERATIONS = 10     # PST's tap_it_max


@dataclass
class PowerFlowResult:
    """Solved operating point; arrays indexed like the case's bus table."""

    V: np.ndarray          # complex bus voltages [pu]
    Pg: np.ndarray         # generation per bus [pu], load-flow solution
    Qg: np.ndarray
    Pl: np.ndarray         # load per bus [pu] (as in the case)
    Ql: np.ndarray
    iterations: int
    mismatch: float        # final max |dP| + max |dQ| [pu]
    taps: np.ndarray | None = None        # solved tap ratio per line row (None: as in the case)
    at_q_limit: np.ndarray | None = None  # bus indices of generators held at a reactive limit

    @property
    def Vm(self) -> np.ndarray:
        return np.abs(self.V)

    @property
    def theta_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.V))


def ybus_from_case(case: Case, line: np.ndarray | None = None) -> np.ndarray:
    """Dense bus admittance matrix [pu] of the case as given (lines + bus shunts); ``line`` replaces
    the case's line table (solved taps)."""
    nb = case.n("bus")
    idx = bus_index_map(case)
    Y = np.zeros((nb, nb), complex)
    stamp_branches(Y, *branch_admittances(case.tables["line"] if line is None else line, idx))
    bus = case.tables["bus"]
    Y[np.arange(nb), np.arange(nb)] += bus[:, col_index("bus", "Gsh")] + 1j * bus[:, col_index("bus", "Bsh")]
    add_eqbranches(Y, case, idx)
    return Y


def add_eqbranches(Y: np.ndarray, case: Case, idx: dict[int, int]) -> None:
    """Add the case's equivalent branches (series admittances, any sign) to a bus matrix in place."""
    eq = case.tables.get("eqbranch")
    if eq is None or eq.shape[0] == 0:
        return
    f = np.array([idx[int(b)] for b in eq[:, 0]])
    t = np.array([idx[int(b)] for b in eq[:, 1]])
    y = eq[:, 2] + 1j * eq[:, 3]
    stamp_branches(Y, f, t, y, -y, -y, y)


def _col(case: Case, table: str, name: str, default: float) -> np.ndarray:
    a = case.tables[table]
    try:
        return a[:, col_index(table, name)].astype(float).copy()
    except (KeyError, IndexError):
        return np.full(a.shape[0], default)


def solve_power_flow(case: Case, tol: float = 1e-10, max_iter: int = 30) -> PowerFlowResult:
    """Solve the power flow of ``case`` as PST's loadflow does (see the module docstring); raises
    ConvergenceError if it does not converge. Starting point: the bus table's V and theta; if
    Newton's method diverges from there (PST would stop), it is solved again from a flat start
    (angles 0, PQ buses at 1 pu), with a warning: d2a_em.m's bus 14 starts 22 degrees off its
    neighbour across a 0.005 pu transformer."""
    bus = case.tables["bus"]
    try:
        return _solve(case, bus[:, col_index("bus", "V")].astype(float),
                      np.radians(bus[:, col_index("bus", "theta")]), tol, max_iter)
    except ConvergenceError as first:
        btype = bus[:, col_index("bus", "type")].astype(int)
        Vf = np.where(btype == 3, 1.0, bus[:, col_index("bus", "V")].astype(float))
        if np.array_equal(Vf, bus[:, col_index("bus", "V")]) and not np.any(bus[:, col_index("bus", "theta")]):
            raise
        try:
            pf = _solve(case, Vf, np.zeros(Vf.size), tol, max_iter)
        except ConvergenceError:
            raise first from None
        log.warning("%s; solved from a flat start instead", first)
        return pf


def _solve(case: Case, Vm0: np.ndarray, th0: np.ndarray, tol: float, max_iter: int) -> PowerFlowResult:
    bus = case.tables["bus"]
    btype0 = bus[:, col_index("bus", "type")].astype(int)
    qmax = _col(case, "bus", "Qg_max", 0.0)
    qmin = _col(case, "bus", "Qg_min", 0.0)
    qmax[qmax == 0] = 9999.0
    qmin[qmin == 0] = -9999.0
    vmax = _col(case, "bus", "Vmax", 0.0)
    vmin = _col(case, "bus", "Vmin", 0.0)
    vmax[vmax == 0] = 1.5
    vmin[vmin == 0] = 0.5
    line = case.tables["line"].copy()
    tap_max = _col(case, "line", "tap_max", 0.0)
    changers = np.flatnonzero(tap_max != 0)
    idx = bus_index_map(case)
    to_idx = np.array([idx[int(b)] for b in line[:, 1]], int) if line.shape[0] else np.zeros(0, int)
    Pl = bus[:, col_index("bus", "Pl")].copy()
    Ql0 = bus[:, col_index("bus", "Ql")].copy()
    total = 0
    for tap_it in range(TAP_ITERATIONS):
        Y = ybus_from_case(case, line)
        sol = _newton(Y, btype0, Vm0, th0, bus[:, col_index("bus", "Pg")].copy(), bus[:, col_index("bus", "Qg")].copy(),
                      Pl, Ql0.copy(), qmax, qmin, vmin, vmax, tol, max_iter)
        Vm, th = sol["Vm"], sol["th"]
        total += sol["it"]
        if not changers.size or not _move_taps(line, to_idx, Vm, vmin, vmax):
            break
    mis = sol["mis"]
    if mis > max(tol, PST_TOL):
        at = "" if not changers.size else f" after {tap_it + 1} tap iterations"
        lim = np.flatnonzero((Vm >= vmax) | (Vm <= vmin))
        why = (f"; bus voltages held at their limits: {', '.join(str(int(b)) for b in case.bus_numbers[lim][:8])}"
               if lim.size else "")
        raise ConvergenceError(f"power flow of {case.name} did not converge in {max_iter} iterations{at} "
                               f"(max mismatch {mis:.3e} pu){why}")
    V = Vm * np.exp(1j * th)
    S = V * np.conj(Y @ V)
    btype = sol["btype"]
    gen = btype0 != 3
    Pg_out = bus[:, col_index("bus", "Pg")].copy()
    Qg_out = bus[:, col_index("bus", "Qg")].copy()
    Pg_out[gen] = S.real[gen] + Pl[gen]
    Qg_out[gen] = S.imag[gen] + Ql0[gen]
    limited = np.flatnonzero((btype0 == 2) & (btype != 2))
    Qg_out[limited] = sol["qlim"][limited]     # PST reports a limited generator at its limit
    taps = line[:, col_index("line", "tap")].copy()
    return PowerFlowResult(V=V, Pg=Pg_out, Qg=Qg_out, Pl=Pl, Ql=Ql0, iterations=total, mismatch=mis,
                           taps=None if np.array_equal(taps, case.tables["line"][:, col_index("line", "tap")]) else taps,
                           at_q_limit=limited)


def _newton(Y, btype0, Vm, th, Pg, Qg, Pl, Ql, qmax, qmin, vmin, vmax, tol, max_iter):
    """PST's inner loop: Newton steps, voltage clamping and reactive limits (a PV bus beyond a limit
    becomes PQ with its net reactive injection at the limit)."""
    Vm, th = Vm.copy(), th.copy()
    btype = btype0.copy()
    qlim = np.zeros_like(Vm)

    def sets():
        return np.flatnonzero(btype == 2), np.flatnonzero(btype == 3)

    def mismatch():
        V = Vm * np.exp(1j * th)
        S = V * np.conj(Y @ V)
        dP = (Pg - Pl - S.real)[pvpq]
        dQ = (Qg - Ql - S.imag)[pq]
        m = (float(np.max(np.abs(dP))) if dP.size else 0.0) + (float(np.max(np.abs(dQ))) if dQ.size else 0.0)
        return V, S, dP, dQ, m

    pv, pq = sets()
    pvpq = np.concatenate([pv, pq])
    V, S, dP, dQ, mis = mismatch()
    it = 0
    while mis > tol and it < max_iter:
        it += 1
        dS_dVa, dS_dVm = _dS_dV(Y, V)
        J = np.block([
            [dS_dVa.real[np.ix_(pvpq, pvpq)], dS_dVm.real[np.ix_(pvpq, pq)]],
            [dS_dVa.imag[np.ix_(pq, pvpq)], dS_dVm.imag[np.ix_(pq, pq)]],
        ])
        try:
            dx = np.linalg.solve(J, np.concatenate([dP, dQ]))
        except np.linalg.LinAlgError:
            raise ConvergenceError("power flow: singular Jacobian (an island without a generator bus?)") from None
        Vm[pq] += dx[pvpq.size:]
        np.clip(Vm, vmin, vmax, out=Vm)
        th[pvpq] += dx[:pvpq.size]
        V, S, dP, dQ, mis = mismatch()
        if not np.isfinite(mis):
            break
        g = np.flatnonzero(btype == 2)
        Qg[g] = S.imag[g] + Ql[g]
        over, under = g[Qg[g] > qmax[g]], g[Qg[g] < qmin[g]]
        if over.size or under.size:
            for k, lim in ((over, qmax), (under, qmin)):
                Qg[k] = 0.0
                Ql[k] -= lim[k]
                qlim[k] = lim[k]
                btype[k] = 3
            pv, pq = sets()
            pvpq = np.concatenate([pv, pq])
            V, S, dP, dQ, mis = mismatch()
            mis = max(mis, 2 * tol)   # PST's convergence flag was set before the switch; go on
    return {"Vm": Vm, "th": th, "it": it, "mis": mis, "btype": btype, "qlim": qlim}


def _move_taps(line, to_idx, Vm, vmin, vmax) -> bool:
    """PST lftap: move the taps of the tap changers whose to bus is at a voltage limit. True if a
    tap moved (PST solves again whenever a bus is at a limit; without a move that solve repeats)."""
    hi, lo = Vm >= vmax, Vm <= vmin
    if not (hi.any() or lo.any()):
        return False
    moved = False
    ct, cmx, cmn, cst = (col_index("line", n) for n in ("tap", "tap_max", "tap_min", "tap_step"))
    for b in np.flatnonzero(hi | lo):
        rows = np.flatnonzero(to_idx == b)
        if not rows.size or np.any(line[rows, cmx] == 0):
            continue
        for r in rows:
            step, tmin, tmax = line[r, cst], line[r, cmn], line[r, cmx]
            if hi[b]:
                err = (Vm[b] - vmax[b]) / vmax[b]
                if err < step or step == 0:
                    tap = line[r, ct] + step
                else:
                    tap = np.ceil((line[r, ct] + err - tmin) / step) * step + tmin
            else:
                err = (vmin[b] - Vm[b]) / vmin[b]
                if err < step or step == 0:
                    tap = line[r, ct] - step
                else:
                    tap = np.fix((line[r, ct] - err - tmin) / step) * step + tmin
            tap = min(tmax, max(tap, tmin))
            moved |= bool(tap != line[r, ct])
            line[r, ct] = tap
    return moved


def _dS_dV(Y: np.ndarray, V: np.ndarray):
    """Partial derivatives of the complex bus injections S = V conj(Y V) w.r.t. angle and magnitude
    (the diagonal products written as broadcasts)."""
    I = Y @ V
    Vn = V / np.abs(V)
    dS_dVa = 1j * V[:, None] * np.conj(np.diag(I) - Y * V[None, :])
    dS_dVm = V[:, None] * np.conj(Y * Vn[None, :])
    dS_dVm[np.diag_indices_from(dS_dVm)] += np.conj(I) * Vn
    return dS_dVa, dS_dVm


def line_flows(case: Case, pf: PowerFlowResult) -> tuple[np.ndarray, np.ndarray]:
    """Complex power [pu] entering each line row at its from and at its to bus, at the solution
    ``pf`` (with its solved taps)."""
    line = case.tables["line"]
    if pf.taps is not None:
        line = line.copy()
        line[:, col_index("line", "tap")] = pf.taps
    f, t, yff, yft, ytf, ytt = branch_admittances(line, bus_index_map(case))
    V = pf.V
    return V[f] * np.conj(yff * V[f] + yft * V[t]), V[t] * np.conj(ytf * V[f] + ytt * V[t])
