"""IEEE ST3 compound-source controlled-rectifier exciter (PST exc_st3, exc_con type 3). Machine base.

    V_TR' = (V_t - V_TR)/TR                                   (V_TR = V_t without TR)
    V_I   = clip(V_ref + u + pss - V_TR, VImin, VImax)
    V_As' = (KJ V_I - V_As)/TB,   V_A = (TC/TB) KJ V_I + (1 - TC/TB) V_As      (V_A = KJ V_I without TB)
    V_R'  = (KA (V_A - min(VGmax, KG E_fd)) - V_R)/TA,  V_R within [VRmin, VRmax] (anti-windup)
    E_fd  = min(V_R V_B, EFDmax),  V_B = V_E F_EX(I_N)
with the rectifier supply V_E = |K_P V_t + j (K_I + K_P X_L) I_t| (K_P = KP e^{j thetaP}; V_t, I_t
terminal voltage and current phasors), I_N = KC I_fd / V_E (I_fd: the field current) and the
rectifier regulation F_EX = 1 - 0.5771 I_N (I_N < 0.433), sqrt(0.75 - I_N^2) (< 0.75),
1.732 (1 - I_N) (>= 0.75, not below 0).

Initialisation as PST's: E_fd0 from the machine, V_R0 = E_fd0/V_B0, V_A0 = V_R0/KA + min(VGmax,
KG E_fd0), V_I0 = V_A0/KJ, V_ref = V_t0 + V_I0; E_fd0 above EFDmax or V_I0 outside its limits is an
error naming the unit (PST stops there). Two PST quirks are not reproduced, because they make the
start an non-equilibrium: its vectorized initialisation takes the terminal angle of the bus whose
index is the machine's number and raises I_N to the power 0.2 in the middle range of F_EX (its
dynamics use the bus angle and the square); and F_EX's last segment is 1.732 (1 - I_N) throughout
(PST's initialisation has 1.708).
States (3, n): V_TR, V_As, V_R.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

T_MIN = 0.001  # s
STATE_NAMES = ("vtr", "vas", "vr")


@dataclass(frozen=True, eq=False)
class ST3Params:
    gen: np.ndarray
    TR: np.ndarray
    KA: np.ndarray
    TA: np.ndarray
    TB: np.ndarray
    pot: np.ndarray      # TC/TB (1 without TB)
    VRmax: np.ndarray
    VRmin: np.ndarray
    VImax: np.ndarray
    VImin: np.ndarray
    KJ: np.ndarray
    KP: np.ndarray       # complex K_P e^{j thetaP}
    KI: np.ndarray
    XL: np.ndarray
    KC: np.ndarray
    Efd_max: np.ndarray
    KG: np.ndarray
    VGmax: np.ndarray
    has_TR: np.ndarray
    has_TB: np.ndarray

    @property
    def n(self) -> int:
        return self.gen.size

    @property
    def active(self) -> np.ndarray:
        return np.vstack([self.has_TR, self.has_TB, np.ones(self.n, bool)])


def st3_params(case: Case, gen_idx: dict[int, int]) -> ST3Params:
    a = case.tables["exciter_st3"]
    c = lambda name: a[:, col_index("exciter_st3", name)].astype(float).copy()  # noqa: E731
    TR, TB, TC = c("TR"), c("TB"), c("TC")
    has_TR, has_TB = TR >= T_MIN, TB >= T_MIN
    KA = c("KA")
    return ST3Params(
        gen=np.array([gen_idx[int(g)] for g in a[:, 1]], int), TR=np.where(has_TR, TR, 1.0),
        KA=np.where(KA == 0, 1.0, KA), TA=c("TA"), TB=np.where(has_TB, TB, 1.0),
        pot=np.where(has_TB, TC / np.where(has_TB, TB, 1.0), 1.0), VRmax=c("VRmax"), VRmin=c("VRmin"),
        VImax=c("VImax"), VImin=c("VImin"), KJ=c("KJ"), KP=c("KP") * np.exp(1j * np.radians(c("thetaP"))),
        KI=c("KI"), XL=c("XL"), KC=c("KC"), Efd_max=c("Efd_max"), KG=c("KG"), VGmax=c("VGmax"),
        has_TR=has_TR, has_TB=has_TB)


def rectifier_regulation(IN: np.ndarray) -> np.ndarray:
    """F_EX(I_N) of the IEEE ST3 rectifier (continuous at 0.433 and 0.75 to 3 digits)."""
    return np.where(IN < 0.433, 1.0 - 0.5771 * IN,
                    np.where(IN < 0.75, np.sqrt(np.maximum(0.75 - IN ** 2, 0.0)),
                             np.maximum(1.732 * (1.0 - IN), 0.0)))


def supply_voltage(p: ST3Params, Vt: np.ndarray, It: np.ndarray) -> np.ndarray:
    """V_E = |K_P V_t + j (K_I + K_P X_L) I_t| for terminal voltage and current phasors (machine base,
    any common frame)."""
    return np.abs(p.KP * Vt + 1j * (p.KI + p.KP * p.XL) * It)


def st3_init(p: ST3Params, efd0: np.ndarray, Vt: np.ndarray, It: np.ndarray, names=None):
    """States (3, n) and V_ref; ValueError naming the unit for PST's initialisation errors."""
    who = (lambda k: names[k]) if names is not None else (lambda k: f"ST3 exciter row {k + 1}")
    over = np.flatnonzero(efd0 > p.Efd_max)
    if over.size:
        k = int(over[0])
        raise ValueError(f"exciter of {who(k)} (IEEE ST3): initial E_fd = {efd0[k]:.4g} pu exceeds EFDmax = "
                         f"{p.Efd_max[k]:.4g} pu (PST's exc_st3 stops here too)")
    VE = supply_voltage(p, Vt, It)
    if np.any(VE < 1e-6):
        k = int(np.flatnonzero(VE < 1e-6)[0])
        raise ValueError(f"exciter of {who(k)} (IEEE ST3): no rectifier supply voltage at the initial point")
    VB = VE * rectifier_regulation(p.KC * efd0 / VE)
    if np.any(VB <= 0):
        k = int(np.flatnonzero(VB <= 0)[0])
        raise ValueError(f"exciter of {who(k)} (IEEE ST3): rectifier loading I_N = {p.KC[k] * efd0[k] / VE[k]:.4g} "
                         f"leaves no field voltage (F_EX <= 0 at the initial point)")
    vr = efd0 / VB
    va = vr / p.KA + np.minimum(p.VGmax, p.KG * efd0)
    vi = va / p.KJ
    for bad, lim, what in ((vi > p.VImax, p.VImax, "above its maximum VImax"),
                           (vi < p.VImin, p.VImin, "below its minimum VImin")):
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            raise ValueError(f"exciter of {who(k)} (IEEE ST3): initial V_I = {vi[k]:.4g} pu is {what} = "
                             f"{lim[k]:.4g} pu (PST's exc_st3 stops here too)")
    eterm = np.abs(Vt)
    return np.vstack([eterm, va, vr]), eterm + vi


def st3_step(p: ST3Params, x: np.ndarray, vref, u, pss_out, Vt, It, ifd, out: np.ndarray) -> np.ndarray:
    """Derivatives (3, n) into ``out`` and the field voltage E_fd; V_R clamped in place.
    ``Vt``, ``It``: terminal phasors (machine base); ``ifd``: field current [pu]."""
    eterm = np.abs(Vt)
    vtr = np.where(p.has_TR, x[0], eterm)
    out[0] = np.where(p.has_TR, (eterm - x[0]) / p.TR, 0.0)
    vi = np.minimum(np.maximum(vref + u + pss_out - vtr, p.VImin), p.VImax)
    kv = p.KJ * vi
    out[1] = np.where(p.has_TB, (kv - x[1]) / p.TB, 0.0)
    va = np.where(p.has_TB, p.pot * kv + (1 - p.pot) * x[1], kv)
    over, under = x[2] > p.VRmax, x[2] < p.VRmin
    x[2] = np.minimum(np.maximum(x[2], p.VRmin), p.VRmax)
    VE = supply_voltage(p, Vt, It)
    IN = np.where(VE > 1e-6, p.KC * ifd / np.maximum(VE, 1e-6), 2.0)
    efd = np.minimum(x[2] * VE * rectifier_regulation(IN), p.Efd_max)
    d = (p.KA * (va - np.minimum(p.VGmax, p.KG * efd)) - x[2]) / p.TA
    out[2] = np.where((over & (d > 0)) | (under & (d < 0)), 0.0, d)
    return efd
