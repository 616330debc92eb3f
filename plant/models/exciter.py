"""Excitation systems: PST's simple static exciter (smpexc, exc_con type 0) and IEEE DC1/DC2
(exc_dc12, types 1 and 2), vectorized over the units of each model.

Signals are pu of terminal voltage / field voltage of the machine. The supplementary input ``u``
(PST's exc_sig) and the PSS output both enter the voltage-error summing junction:

    err = V_ref + u + pss_out - V_TR  (- V_FB for DC)

Time constants below 0.001 s mean the block is absent (PST convention).

Static exciter states (3, n): V_TR (transducer), V_As (lead-lag), E_fd.
DC exciter states (5, n): V_TR, V_As, V_R (regulator), E_fd, R_f (rate feedback).

``pst_compat`` reproduces PST: an algebraic static exciter (TA = 0) feeds the machine its unclipped
field voltage, and the static E_fd anti-windup never zeroes the derivative (PST's misspelt variable);
without it the limits act on the machine and as proper non-windup limits.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

T_MIN = 0.001  # s
_any = np.logical_or.reduce

STATIC_STATES = ("vtr", "vas", "efd")
DC_STATES = ("vtr", "vas", "vr", "efd", "rf")


@dataclass(frozen=True, eq=False)
class StaticExciterParams:
    gen: np.ndarray     # machine index (0-based)
    TR: np.ndarray
    KA: np.ndarray
    TA: np.ndarray
    TB: np.ndarray
    TC: np.ndarray
    Efd_max: np.ndarray
    Efd_min: np.ndarray
    has_TR: np.ndarray
    has_TA: np.ndarray
    has_TB: np.ndarray
    pot: np.ndarray     # TC/TB (1 without lead-lag)
    pot1: np.ndarray    # 1 - pot
    active: np.ndarray  # (3, n)
    inv: dict           # 1/T (0 where the block is absent) and all/none flags, see _inverses

    @property
    def n(self) -> int:
        return self.gen.size


@dataclass(frozen=True, eq=False)
class DCExciterParams:
    gen: np.ndarray
    dc2: np.ndarray     # bus-fed (DC2): regulator limits scale with V_t
    TR: np.ndarray
    KA: np.ndarray
    TA: np.ndarray
    TB: np.ndarray
    TC: np.ndarray
    VRmax: np.ndarray
    VRmin: np.ndarray
    KE: np.ndarray
    TE: np.ndarray
    Asat: np.ndarray
    Bsat: np.ndarray
    KF: np.ndarray
    TF: np.ndarray
    has_TR: np.ndarray
    has_TA: np.ndarray
    has_TB: np.ndarray
    has_TE: np.ndarray
    pot: np.ndarray
    pot1: np.ndarray
    active: np.ndarray  # (5, n)
    inv: dict

    @property
    def n(self) -> int:
        return self.gen.size


def _inverses(**blocks) -> dict:
    """For each block T: 'iT' = 1/T where present else 0, 'T_all' and 'T_none' flags (fast paths)."""
    out = {}
    for name, (T, has) in blocks.items():
        out["i" + name] = np.where(has, 1.0 / np.where(has, T, 1.0), 0.0)
        out[name + "_all"] = bool(np.all(has))
        out[name + "_none"] = not bool(np.any(has))
    return out


def _pick(p, name: str, has, a, b):
    """np.where(has, a, b) with the all/none fast paths of block ``name``."""
    if p.inv[name + "_all"]:
        return a
    if p.inv[name + "_none"]:
        return b
    return np.where(has, a, b)


def static_params(case: Case, gen_idx: dict[int, int]) -> StaticExciterParams:
    a = case.tables["exciter_static"]
    c = lambda name: a[:, col_index("exciter_static", name)].astype(float).copy()  # noqa: E731
    TR, TA, TB, TC = c("TR"), c("TA"), c("TB"), c("TC")
    has_TR, has_TA, has_TB = TR >= T_MIN, TA >= T_MIN, TB >= T_MIN
    pot = np.where(has_TB, TC / np.where(has_TB, TB, 1.0), 1.0)
    active = np.vstack([has_TR, has_TB, has_TA])
    return StaticExciterParams(
        gen=np.array([gen_idx[int(g)] for g in a[:, 0]], dtype=int), TR=TR, KA=c("KA"), TA=TA, TB=TB,
        TC=TC, Efd_max=c("Efd_max"), Efd_min=c("Efd_min"), has_TR=has_TR, has_TA=has_TA, has_TB=has_TB,
        pot=pot, pot1=1.0 - pot, active=active, inv=_inverses(TR=(TR, has_TR), TA=(TA, has_TA), TB=(TB, has_TB)))


def dc_params(case: Case, gen_idx: dict[int, int]) -> DCExciterParams:
    a = case.tables["exciter_dc"]
    c = lambda name: a[:, col_index("exciter_dc", name)].astype(float).copy()  # noqa: E731
    TR, TA, TB, TC, TE = c("TR"), c("TA"), c("TB"), c("TC"), c("TE")
    E1, SE1, E2, SE2 = c("E1"), c("SE1"), c("E2"), c("SE2")
    has_TE = TE >= T_MIN
    with np.errstate(divide="ignore", invalid="ignore"):
        Bsat = np.where(E2 != 0, np.log(SE2 * E2 / (SE1 * E1)) / (E2 - E1), SE2)
        Asat = np.where(E2 != 0, SE1 / np.exp(Bsat * E1), SE1)
    Asat = np.where(np.isfinite(Asat), Asat, 0.0)
    Bsat = np.where(np.isfinite(Bsat), Bsat, 0.0)
    Asat = np.where(has_TE, Asat, 0.0)
    Bsat = np.where(has_TE, Bsat, 0.0)
    has_TR, has_TA, has_TB = TR >= T_MIN, TA >= T_MIN, TB >= T_MIN
    pot = np.where(has_TB, TC / np.where(has_TB, TB, 1.0), 1.0)
    active = np.vstack([has_TR, has_TB, has_TA, has_TE, np.ones_like(has_TR)])
    return DCExciterParams(
        gen=np.array([gen_idx[int(g)] for g in a[:, 1]], dtype=int), dc2=a[:, 0] == 2, TR=TR, KA=c("KA"),
        TA=TA, TB=TB, TC=TC, VRmax=c("VRmax"), VRmin=c("VRmin"), KE=c("KE"), TE=TE, Asat=Asat, Bsat=Bsat,
        KF=c("KF"), TF=c("TF"), has_TR=has_TR, has_TA=has_TA, has_TB=has_TB, has_TE=has_TE, pot=pot, pot1=1.0 - pot,
        active=active, inv={**_inverses(TR=(TR, has_TR), TA=(TA, has_TA), TB=(TB, has_TB), TE=(TE, has_TE)),
                            "kf_tf": c("KF") / c("TF"), "iTF": 1.0 / c("TF"), "sat": bool(np.any(Asat != 0)),
                            "dc2": bool(np.any(a[:, 0] == 2))})


# ---------------------------------------------------------------------------------------- static


def static_init(p: StaticExciterParams, vex0: np.ndarray, eterm0: np.ndarray):
    """States (3, n) and V_ref for field voltages vex0 and terminal voltages eterm0 of the units."""
    va = vex0 / p.KA
    x = np.vstack([eterm0, va, vex0])
    vref = eterm0 + va
    return x, vref


def static_step(p: StaticExciterParams, x: np.ndarray, vref, u, pss_out, pss_field, eterm, pst_compat: bool,
                out: np.ndarray) -> np.ndarray:
    """Derivatives (written to ``out``) and the field voltage fed to the machines.

    ``pss_field`` is the PSS output used for the machine's field voltage (PST's stage ordering in compat
    mode, else the same as ``pss_out``). The E_fd state of units with TA is clamped in place.
    """
    iv = p.inv
    vtr = x[0] if iv["TR_all"] else _pick(p, "TR", p.has_TR, x[0], eterm)
    err = vref + u + pss_out - vtr
    va = err if iv["TB_none"] else p.pot * err + p.pot1 * _pick(p, "TB", p.has_TB, x[1], err)
    np.multiply(eterm - x[0], iv["iTR"], out=out[0])
    np.multiply(err - x[1], iv["iTB"], out=out[1])
    # TA > 0: E_fd is a state with limits; the derivative uses the unclamped state (PST order)
    efd = x[2]
    defd = (p.KA * va - efd) * iv["iTA"]
    efd0 = efd
    if not iv["TA_none"]:
        over, under = efd > p.Efd_max, efd < p.Efd_min
        if _any(over) or _any(under):
            efd0 = efd.copy()
            x[2] = np.where(p.has_TA, np.minimum(np.maximum(efd0, p.Efd_min), p.Efd_max), efd0)
            if not pst_compat:
                defd = np.where((over & (defd > 0)) | (under & (defd < 0)), 0.0, defd)
    out[2] = defd
    if iv["TA_all"]:
        return efd0 if pst_compat else x[2]
    # field voltage seen by the machine from the algebraic (TA = 0) units
    if pst_compat:
        va_f = va + p.pot * (pss_field - pss_out)
        alg = p.KA * va_f
    else:
        alg = np.minimum(np.maximum(p.KA * va, p.Efd_min), p.Efd_max)
    return _pick(p, "TA", p.has_TA, efd0 if pst_compat else x[2], alg)


# ---------------------------------------------------------------------------------------- DC


def dc_init(p: DCExciterParams, vex0: np.ndarray, eterm0: np.ndarray, names=None):
    """States (5, n) and V_ref; raises ValueError naming the unit and the limit if V_R0 violates its
    limits (PST's exc_dc12 stops there: 'V_R exceeds upper limit' / 'V_R under lower limit').
    ``names``: unit names for the message (default: exciter rows)."""
    efd = vex0
    se = p.Asat * np.exp(p.Bsat * np.abs(efd)) * np.sign(efd)
    vr = np.where(p.has_TE, (p.KE + se) * efd, efd)
    mult = np.where(p.dc2, eterm0, 1.0)
    hi, lo = p.VRmax * mult, p.VRmin * mult
    over, under = vr > hi + 1e-12, vr < lo - 1e-12
    if np.any(over | under):
        msgs = []
        for k in np.flatnonzero(over | under):
            who = names[k] if names is not None else f"DC exciter row {k + 1}"
            kind = "DC2" if p.dc2[k] else "DC1"
            if over[k]:
                msgs.append(f"exciter of {who} (IEEE {kind}): initial V_R = {vr[k]:.4g} pu exceeds its upper limit "
                            f"VRmax{' x Vt' if p.dc2[k] else ''} = {hi[k]:.4g} pu (E_fd0 = {efd[k]:.4g} pu)")
            else:
                msgs.append(f"exciter of {who} (IEEE {kind}): initial V_R = {vr[k]:.4g} pu is under its lower limit "
                            f"VRmin{' x Vt' if p.dc2[k] else ''} = {lo[k]:.4g} pu (E_fd0 = {efd[k]:.4g} pu)")
        raise ValueError("; ".join(msgs) + ": the operating point is outside what the exciter can hold "
                         "(PST's exc_dc12 stops here too)")
    va = vr / p.KA
    x = np.vstack([eterm0, va, vr, efd, efd])
    vref = eterm0 + va
    return x, vref


def dc_step(p: DCExciterParams, x: np.ndarray, vref, u, pss_out, eterm, out: np.ndarray) -> np.ndarray:
    """Derivatives (to ``out``) and field voltage; V_R at a limit is clamped in place (PST)."""
    iv = p.inv
    vtr = x[0] if iv["TR_all"] else _pick(p, "TR", p.has_TR, x[0], eterm)
    rf = x[3] - x[4]
    err = vref + u + pss_out - vtr - iv["kf_tf"] * rf
    va = err if iv["TB_none"] else p.pot * err + p.pot1 * _pick(p, "TB", p.has_TB, x[1], err)
    np.multiply(eterm - x[0], iv["iTR"], out=out[0])
    np.multiply(err - x[1], iv["iTB"], out=out[1])
    if iv["dc2"]:
        mult = np.where(p.dc2, eterm, 1.0)
        hi, lo = p.VRmax * mult, p.VRmin * mult
    else:
        hi, lo = p.VRmax, p.VRmin
    kva = p.KA * va
    vr = x[2]
    dvr = (kva - vr) * iv["iTA"]
    over, under = vr > hi, vr < lo
    if _any(over) or _any(under):
        x[2] = np.where(p.has_TA, np.minimum(np.maximum(vr, lo), hi), vr)
        dvr = np.where((over & (dvr > 0)) | (under & (dvr < 0)), 0.0, dvr)
    if not iv["TA_all"]:
        vr = np.where(p.has_TA, x[2], np.minimum(np.maximum(kva, lo), hi))
    out[2] = dvr
    efd = x[3] if iv["TE_all"] else _pick(p, "TE", p.has_TE, x[3], vr)
    if iv["sat"]:
        se = p.Asat * np.exp(p.Bsat * np.abs(efd)) * np.sign(efd)
        np.multiply(vr - (p.KE + se) * efd, iv["iTE"], out=out[3])
    else:
        np.multiply(vr - p.KE * efd, iv["iTE"], out=out[3])
    np.multiply(rf if iv["TE_all"] else efd - x[4], iv["iTF"], out=out[4])
    return efd
