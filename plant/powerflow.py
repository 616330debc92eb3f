"""Newton-Raphson power flow (polar form), PST loadflow conventions.

Loads are constant power in the power flow; generator (type 2) buses hold V at its set point and
inject their scheduled Pg; the swing bus (type 1) holds V and angle. Reactive limits are not
enforced (data16m has none active). All quantities per unit on the system base; angles in radians
inside, degrees in the bus table.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .case import Case, col_index
from .errors import ConvergenceError
from .network import branch_admittances, bus_index_map


@dataclass
class PowerFlowResult:
    """Solved operating point; arrays indexed like the case's bus table."""

    V: np.ndarray          # complex bus voltages [pu]
    Pg: np.ndarray         # generation per bus [pu], load-flow solution
    Qg: np.ndarray
    Pl: np.ndarray         # load per bus [pu] (as in the case)
    Ql: np.ndarray
    iterations: int
    mismatch: float        # final max |mismatch| [pu]

    @property
    def Vm(self) -> np.ndarray:
        return np.abs(self.V)

    @property
    def theta_deg(self) -> np.ndarray:
        return np.degrees(np.angle(self.V))


def ybus_from_case(case: Case) -> np.ndarray:
    """Dense bus admittance matrix [pu] of the case as given (lines + bus shunts)."""
    nb = case.n("bus")
    idx = bus_index_map(case)
    f, t, yff, yft, ytf, ytt = branch_admittances(case.tables["line"], idx)
    Y = np.zeros((nb, nb), complex)
    np.add.at(Y, (f, f), yff)
    np.add.at(Y, (f, t), yft)
    np.add.at(Y, (t, f), ytf)
    np.add.at(Y, (t, t), ytt)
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
    np.add.at(Y, (f, f), y)
    np.add.at(Y, (t, t), y)
    np.add.at(Y, (f, t), -y)
    np.add.at(Y, (t, f), -y)


def solve_power_flow(case: Case, tol: float = 1e-10, max_iter: int = 30) -> PowerFlowResult:
    """Solve the power flow of ``case``; raises ConvergenceError if it does not converge.

    Starting point: the bus table's V and theta (flat start where they are 1 and 0).
    """
    bus = case.tables["bus"]
    btype = bus[:, col_index("bus", "type")].astype(int)
    Vm = bus[:, col_index("bus", "V")].astype(float).copy()
    th = np.radians(bus[:, col_index("bus", "theta")])
    Pg = bus[:, col_index("bus", "Pg")].copy()
    Qg = bus[:, col_index("bus", "Qg")].copy()
    Pl = bus[:, col_index("bus", "Pl")].copy()
    Ql = bus[:, col_index("bus", "Ql")].copy()
    Y = ybus_from_case(case)
    pv = np.flatnonzero(btype == 2)
    pq = np.flatnonzero(btype == 3)
    pvpq = np.concatenate([pv, pq])
    Psp = Pg - Pl
    Qsp = Qg - Ql
    it = 0
    mis = np.inf
    for it in range(max_iter + 1):
        V = Vm * np.exp(1j * th)
        S = V * np.conj(Y @ V)
        dP = Psp[pvpq] - S.real[pvpq]
        dQ = Qsp[pq] - S.imag[pq]
        F = np.concatenate([dP, dQ])
        mis = float(np.max(np.abs(F))) if F.size else 0.0
        if mis < tol:
            break
        if it == max_iter:
            raise ConvergenceError(f"power flow of {case.name} did not converge in {max_iter} iterations "
                                   f"(max mismatch {mis:.3e} pu)")
        dS_dVa, dS_dVm = _dS_dV(Y, V)
        J = np.block([
            [dS_dVa.real[np.ix_(pvpq, pvpq)], dS_dVm.real[np.ix_(pvpq, pq)]],
            [dS_dVa.imag[np.ix_(pq, pvpq)], dS_dVm.imag[np.ix_(pq, pq)]],
        ])
        dx = np.linalg.solve(J, F)
        th[pvpq] += dx[: pvpq.size]
        Vm[pq] += dx[pvpq.size:]
    V = Vm * np.exp(1j * th)
    S = V * np.conj(Y @ V)
    gen = btype != 3
    Pg_out = Pg.copy()
    Qg_out = Qg.copy()
    Pg_out[gen] = S.real[gen] + Pl[gen]
    Qg_out[gen] = S.imag[gen] + Ql[gen]
    return PowerFlowResult(V=V, Pg=Pg_out, Qg=Qg_out, Pl=Pl, Ql=Ql, iterations=it, mismatch=mis)


def _dS_dV(Y: np.ndarray, V: np.ndarray):
    """Partial derivatives of the complex bus injections S = V conj(Y V) w.r.t. angle and magnitude."""
    I = Y @ V
    dV = np.diag(V)
    dI = np.diag(I)
    dVn = np.diag(V / np.abs(V))
    dS_dVa = 1j * dV @ np.conj(dI - Y @ dV)
    dS_dVm = dV @ np.conj(Y @ dVn) + np.conj(dI) @ dVn
    return dS_dVa, dS_dVm
