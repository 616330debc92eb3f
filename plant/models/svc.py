"""Static VAr compensator (PST svc): a controlled shunt susceptance at a bus, regulating its voltage.

    err = V_ref + u - |V_bus|
    Tb B_con' = -B_con + (1 - Tc/Tb) err                  (lead-lag; absent when Tb = 0)
    T  B_cv'  = -B_cv + K ((Tc/Tb) err + B_con)           B_cv clamped to [Bmin, Bmax], outward
                                                          derivative zeroed (PST's anti-windup)
B_cv [pu, system base] is a shunt j B_cv at the bus (capacitive for B_cv > 0: it supplies
B_cv |V|^2 of reactive power). At the load-flow point it supplies the bus's generated reactive
power: B_cv0 = Q_g / |V0|^2 (the SVC bus is a PV bus in the load flow; PST's svc moves that Q_g
from the bus into the device), V_ref = |V0| + B_cv0/K, B_con0 = B_cv0 (1 - Tc/Tb)/K.
Table ``svc`` = PST svc_con: id, bus, base MVA, Bmax, Bmin (pu on the SVC base), K, T, Tc, Tb.
States (2, n): B_cv, B_con; input u: PST svc_sig (pu voltage, at the error junction).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

STATE_NAMES = ("B_cv", "B_con")


@dataclass(frozen=True, eq=False)
class SVCParams:
    id: np.ndarray
    bus: np.ndarray      # bus index
    Bmax: np.ndarray     # pu, system base
    Bmin: np.ndarray
    K: np.ndarray
    T: np.ndarray
    ll: np.ndarray       # Tc/Tb (1 without lead-lag)
    Tb: np.ndarray
    has_ll: np.ndarray

    @property
    def n(self) -> int:
        return self.id.size

    @property
    def active(self) -> np.ndarray:
        return np.vstack([np.ones(self.n, bool), self.has_ll])


def svc_params(case: Case, bus_idx: dict[int, int]) -> SVCParams:
    a = case.tables["svc"]
    c = lambda name: a[:, col_index("svc", name)].astype(float).copy()  # noqa: E731
    scale = c("mva") / case.base_mva
    Tb, Tc = c("Tb"), c("Tc")
    has = Tb > 0
    return SVCParams(id=a[:, 0].astype(int), bus=np.array([bus_idx[int(b)] for b in a[:, 1]], int),
                     Bmax=c("Bmax") * scale, Bmin=c("Bmin") * scale, K=c("K"), T=c("T"),
                     ll=np.where(has, Tc / np.where(has, Tb, 1.0), 1.0), Tb=np.where(has, Tb, 1.0), has_ll=has)


def svc_init(p: SVCParams, V0: np.ndarray, Qg0: np.ndarray, names=None):
    """States (2, n) and V_ref from the load-flow voltage magnitude and reactive generation at the
    SVC buses; ValueError naming the unit if B_cv0 is outside its limits (PST stops there)."""
    Bcv = Qg0 / V0 ** 2
    bad = (Bcv > p.Bmax + 1e-12) | (Bcv < p.Bmin - 1e-12)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        who = names[k] if names is not None else f"svc row {k + 1}"
        side = "exceeds its maximum" if Bcv[k] > p.Bmax[k] else "is below its minimum"
        raise ValueError(f"{who}: initial susceptance B_cv = {Bcv[k]:.4g} pu {side} "
                         f"({p.Bmin[k]:.4g}..{p.Bmax[k]:.4g} pu on 100 MVA; PST's svc stops here too)")
    vref = V0 + Bcv / p.K
    x = np.vstack([Bcv, np.where(p.has_ll, Bcv * (1 - p.ll) / p.K, 0.0)])
    return x, vref


def svc_susceptance(p: SVCParams, x: np.ndarray) -> np.ndarray:
    """B_cv within its limits [pu, system base]."""
    return np.minimum(np.maximum(x[0], p.Bmin), p.Bmax)


def svc_step(p: SVCParams, x: np.ndarray, vref, u, Vm, out: np.ndarray) -> None:
    """Derivatives (2, n) into ``out`` for bus voltage magnitudes Vm; B_cv clamped in place."""
    err = vref + u - Vm
    out[1] = np.where(p.has_ll, (-x[1] + (1 - p.ll) * err) / p.Tb, 0.0)
    d = (-x[0] + p.K * (err * p.ll + np.where(p.has_ll, x[1], 0.0))) / p.T
    over, under = x[0] > p.Bmax, x[0] < p.Bmin
    x[0] = np.minimum(np.maximum(x[0], p.Bmin), p.Bmax)
    out[0] = np.where((over & (d > 0)) | (under & (d < 0)), 0.0, d)
