"""Turbine-governor, PST ``tg`` (type 1): servo, governor lead-lag, reheater. Machine base.

    P_ord = clip(P_ref + K (w_ref - omega) + u, 0, Tmax)     (K = 1/R; u: supplementary power order)
    Ts x1' = P_ord - x1
    Tc x2' = (1 - T3/Tc) x1 - x2,          y2  = x2 + (T3/Tc) x1
    T5 x3' = (1 - T4/T5) y2 - x3,          P_m = x3 + (T4/T5) y2
States (3, n): x1, x2, x3. P_ref is chosen so that omega = 1 is an equilibrium. From P_ord to P_m:
1/(1 + s Ts) (1 + s T3)/(1 + s Tc) (1 + s T4)/(1 + s T5). T3 and T4 may be negative (PST allows it):
a hydro turbine's water column (1 - s Tw)/(1 + s Tw/2) is T4 = -Tw, T5 = Tw/2 (PST's d19 cases).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

STATE_NAMES = ("x1", "x2", "x3")


@dataclass(frozen=True, eq=False)
class GovernorParams:
    gen: np.ndarray
    wref: np.ndarray
    K: np.ndarray
    Tmax: np.ndarray
    Ts: np.ndarray
    Tc: np.ndarray
    T5: np.ndarray
    a3: np.ndarray   # T3/Tc
    a4: np.ndarray   # T4/T5

    def __post_init__(self):
        for name, v in (("iTs", 1.0 / self.Ts), ("iTc", 1.0 / self.Tc), ("iT5", 1.0 / self.T5),
                        ("one_a3", 1.0 - self.a3), ("one_a4", 1.0 - self.a4)):
            object.__setattr__(self, name, v)

    @property
    def n(self) -> int:
        return self.gen.size


def governor_params(case: Case, gen_idx: dict[int, int]) -> GovernorParams:
    a = case.tables["governor"]
    c = lambda name: a[:, col_index("governor", name)].astype(float).copy()  # noqa: E731
    return GovernorParams(gen=np.array([gen_idx[int(g)] for g in a[:, 1]], dtype=int), wref=c("wref"),
                          K=c("K"), Tmax=c("Tmax"), Ts=c("Ts"), Tc=c("Tc"), T5=c("T5"),
                          a3=c("T3") / c("Tc"), a4=c("T4") / c("T5"))


def governor_init(p: GovernorParams, pm0: np.ndarray, names=None):
    """States (3, n) and P_ref for mechanical power pm0; ValueError naming the unit if pm0 is outside
    [0, Tmax] (PST's tg stops: 'pmech > upper limit, check machine base' / 'pmech < 0')."""
    bad = (pm0 > p.Tmax) | (pm0 < 0)
    if np.any(bad):
        msgs = []
        for k in np.flatnonzero(bad):
            who = names[k] if names is not None else f"governor row {k + 1}"
            lim = f"above its upper limit Tmax = {p.Tmax[k]:.4g}" if pm0[k] > p.Tmax[k] else "below 0"
            msgs.append(f"governor of {who}: initial P_m = {pm0[k]:.4g} pu (machine base) is {lim}")
        raise ValueError("; ".join(msgs) + " (PST's tg stops here too; check the machine base)")
    x = np.vstack([pm0, (1 - p.a3) * pm0, (1 - p.a4) * pm0])
    pref = pm0 - p.K * (p.wref - 1.0)
    return x, pref


def governor_pm(p: GovernorParams, x: np.ndarray) -> np.ndarray:
    """Mechanical power P_m [pu machine base] from the states."""
    return x[2] + p.a4 * (x[1] + p.a3 * x[0])


def governor_step(p: GovernorParams, x: np.ndarray, pref, omega, u, out: np.ndarray) -> None:
    pord = np.minimum(np.maximum(pref + p.K * (p.wref - omega) + u, 0.0), p.Tmax)
    np.multiply(pord - x[0], p.iTs, out=out[0])
    np.multiply(p.one_a3 * x[0] - x[1], p.iTc, out=out[1])
    np.multiply(p.one_a4 * (x[1] + p.a3 * x[0]) - x[2], p.iT5, out=out[2])
