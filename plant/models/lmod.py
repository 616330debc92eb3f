"""Active load modulation (PST lmod): a controlled conductance at a load bus.

    T G' = -G + K u,      G clamped to [Gmin, Gmax] (outward derivative zeroed), G(0) = 0
G [pu, system base] is added as a shunt conductance at the bus (it draws G |V|^2 more active
power); u is PST's lmod_sig. Table ``lmod`` = PST lmod_con: id, bus, base MVA, Gmax, Gmin (pu on
that base), K, T. States (1, n).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

STATE_NAMES = ("G",)


@dataclass(frozen=True, eq=False)
class LmodParams:
    id: np.ndarray
    bus: np.ndarray
    Gmax: np.ndarray     # pu, system base
    Gmin: np.ndarray
    K: np.ndarray
    T: np.ndarray

    @property
    def n(self) -> int:
        return self.id.size


def lmod_params(case: Case, bus_idx: dict[int, int]) -> LmodParams:
    a = case.tables["lmod"]
    c = lambda name: a[:, col_index("lmod", name)].astype(float).copy()  # noqa: E731
    scale = c("mva") / case.base_mva
    return LmodParams(id=a[:, 0].astype(int), bus=np.array([bus_idx[int(b)] for b in a[:, 1]], int),
                      Gmax=c("Gmax") * scale, Gmin=c("Gmin") * scale, K=c("K"), T=c("T"))


def lmod_conductance(p: LmodParams, x: np.ndarray) -> np.ndarray:
    return np.minimum(np.maximum(x[0], p.Gmin), p.Gmax)


def lmod_step(p: LmodParams, x: np.ndarray, u, out: np.ndarray) -> None:
    d = (-x[0] + p.K * u) / p.T
    over, under = x[0] > p.Gmax, x[0] < p.Gmin
    x[0] = np.minimum(np.maximum(x[0], p.Gmin), p.Gmax)
    out[0] = np.where((over & (d > 0)) | (under & (d < 0)), 0.0, d)
