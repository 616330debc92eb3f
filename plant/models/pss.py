"""Power system stabilisers (PST pss, type 1 = speed input, type 2 = electrical power input).

PSS(s) = K * sTw/(1+sTw) * (1+sT1)/(1+sT2) * (1+sT3)/(1+sT4), output clipped to [Vmin, Vmax] and added
to the exciter's error of the same machine. PST 3 gain convention (washout output u - x1, not divided
by Tw; the pre-2011 PST 2 code divided it, a gain 1/Tw smaller). T4 < 0.001 bypasses the second stage.
States (3, n): x1 washout, x2 first lead-lag, x3 second lead-lag. Input u: speed [pu] or P_e [pu
machine base].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

STATE_NAMES = ("x1", "x2", "x3")


@dataclass(frozen=True, eq=False)
class PSSParams:
    gen: np.ndarray      # machine index
    power_input: np.ndarray  # type 2
    K: np.ndarray
    Tw: np.ndarray
    T2: np.ndarray
    T4: np.ndarray
    pot1: np.ndarray     # T1/T2
    pot2: np.ndarray     # T3/T4 (1 if bypassed)
    has_T4: np.ndarray
    Vmax: np.ndarray
    Vmin: np.ndarray
    active: np.ndarray   # (3, n)

    def __post_init__(self):
        # derived constants for the hot path
        object.__setattr__(self, "iTw", 1.0 / self.Tw)
        object.__setattr__(self, "iT2", 1.0 / self.T2)
        object.__setattr__(self, "iT4", 1.0 / self.T4)
        object.__setattr__(self, "all_T4", bool(np.all(self.has_T4)))

    @property
    def n(self) -> int:
        return self.gen.size


def pss_params(case: Case, gen_idx: dict[int, int]) -> PSSParams:
    a = case.tables["pss"]
    c = lambda name: a[:, col_index("pss", name)].astype(float).copy()  # noqa: E731
    T1, T2, T3, T4 = c("T1"), c("T2"), c("T3"), c("T4")
    has_T4 = T4 >= 0.001
    n = a.shape[0]
    return PSSParams(gen=np.array([gen_idx[int(g)] for g in a[:, 1]], dtype=int), power_input=a[:, 0] == 2,
                     K=c("K"), Tw=c("Tw"), T2=T2, T4=np.where(has_T4, T4, 1.0), pot1=T1 / T2,
                     pot2=np.where(has_T4, T3 / np.where(has_T4, T4, 1.0), 1.0), has_T4=has_T4,
                     Vmax=c("Vmax"), Vmin=c("Vmin"),
                     active=np.vstack([np.ones(n, bool), np.ones(n, bool), has_T4]))


def pss_init(p: PSSParams, u0: np.ndarray) -> np.ndarray:
    """States (3, n) at equilibrium for input u0 (washout holds the input, lead-lags zero)."""
    return np.vstack([u0, np.zeros_like(u0), np.zeros_like(u0)])


def pss_equations(K, pot1, pot2, iTw, iT2, iT4, u, x1, x2, x3):
    """The PSS's equations, the one definition: the output before its limits and the three
    derivatives, with the second lead-lag in place (where T4 bypasses it the output is ``v2`` and
    dx3 = 0: the caller picks). Arithmetic only, so the same lines run on arrays of every unit
    (:func:`pss_step`) and on one unit's linear terms (the fused tables of :mod:`.fused`)."""
    v1 = u - x1
    v2 = (pot1 * K) * v1 + x2
    v3 = pot2 * v2 + x3
    return v2, v3, (iTw * v1, iT2 * ((K * (1.0 - pot1)) * v1 - x2), iT4 * ((1.0 - pot2) * v2 - x3))


def pss_step(p: PSSParams, x: np.ndarray, u: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Derivatives into ``out``; returns the clipped output pss_out [pu]."""
    v2, v3, (d1, d2, d3) = pss_equations(p.K, p.pot1, p.pot2, p.iTw, p.iT2, p.iT4, u, x[0], x[1], x[2])
    out[0], out[1] = d1, d2
    if p.all_T4:
        out[2] = d3
    else:
        v3 = np.where(p.has_T4, v3, v2)
        out[2] = np.where(p.has_T4, d3, 0.0)
    return np.minimum(p.Vmax, np.maximum(v3, p.Vmin))
