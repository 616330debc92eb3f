"""Thyristor-controlled series capacitor (PST tcsc): a first-order controlled susceptance.

    T B' = -B + K u,   B clamped to [Bmin, Bmax] with the outward derivative zeroed, B(0) = 0.

B [pu, system base] is added as a series susceptance between the TCSC's two buses (in parallel with the
fixed series capacitor of the line): B > 0 lowers the net capacitive reactance, i.e. less
compensation. u is the modulation input (PST tcsc_sig). States (1, n).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

_any = np.logical_or.reduce

STATE_NAMES = ("B",)


@dataclass(frozen=True, eq=False)
class TCSCParams:
    id: np.ndarray
    K: np.ndarray
    T: np.ndarray
    Bmax: np.ndarray
    Bmin: np.ndarray

    @property
    def n(self) -> int:
        return self.id.size


def tcsc_params(case: Case) -> TCSCParams:
    a = case.tables["tcsc"]
    c = lambda name: a[:, col_index("tcsc", name)].astype(float).copy()  # noqa: E731
    return TCSCParams(id=a[:, 0].astype(int), K=c("K"), T=c("T"), Bmax=c("Bmax"), Bmin=c("Bmin"))


def tcsc_step(p: TCSCParams, x: np.ndarray, u: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Derivative into ``out`` (1, n); clamps B in place; returns the susceptance B."""
    B = x[0]
    dB = (p.K * u - B) / p.T
    over, under = B > p.Bmax, B < p.Bmin
    if _any(over) or _any(under):
        x[0] = np.minimum(np.maximum(B, p.Bmin), p.Bmax)
        dB = np.where((over & (dB > 0)) | (under & (dB < 0)), 0.0, dB)
    out[0] = dB
    return x[0]
