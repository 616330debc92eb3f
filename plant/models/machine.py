"""Synchronous machines: PST's subtransient model (mac_sub), with the one-axis transient (mac_tra)
and classical (mac_em) models written as special cases of the same equations.

States per machine (rows of a (6, n) block): delta [rad, synchronous frame], omega [pu],
E'q, psi_kd, E'd, psi_kq [pu, machine base]; E'd is PST's ``edprime`` = minus the block-diagram E'd.
Currents: i_d, i_q on the machine base; network phasors on the system base; the Park transform is
i_d = sin(d) I_re - cos(d) I_im, i_q = cos(d) I_re + sin(d) I_im, psi = (psi''d + j psi''q) e^{j delta}.

Swing equation (power form, machine base): 2H domega/dt = P_m - T_e - D (omega - 1), with
T_e = P_e,sys S_sys/S_m + ra |i|^2 = psi''d i_q - psi''q i_d.

Model selection from the machine table (PST mac_indx): xd = 0 -> classical, xd != 0 and
x''d = 0 -> transient, otherwise subtransient. The transient model uses x''d = x''q = x'q = x'd
(PST's mac_tra leaves x'q in the E'd equation but initialises with x'd, which is an equilibrium only
if x'q = x'd; we make it one). Unused states of the simpler models are frozen and flagged inactive.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

SUB, TRA, EM = 2, 1, 0
STATE_NAMES = ("delta", "omega", "eqp", "psikd", "edp", "psikq")


@dataclass(frozen=True, eq=False)
class MachineParams:
    """Machine data as arrays over all machines (pu on the machine base unless noted)."""

    mac: np.ndarray     # machine numbers (int)
    bus: np.ndarray     # bus index (0-based, case order)
    kind: np.ndarray    # SUB / TRA / EM
    s: np.ndarray       # S_sys / S_m: system-base -> machine-base current factor
    ra: np.ndarray
    xdpp: np.ndarray    # stator (Norton) reactance: x''d (sub) or x'd (tra, em)
    xqpp: np.ndarray
    xd: np.ndarray
    xdp: np.ndarray
    xqp_init: np.ndarray  # reactance giving E'd at initialisation
    xq_delta: np.ndarray  # reactance locating the q axis at initialisation (xq, or x'd for em)
    xl: np.ndarray
    Tdop: np.ndarray
    Tdopp: np.ndarray
    Tqop: np.ndarray
    Tqopp: np.ndarray
    H: np.ndarray       # s, machine base
    D: np.ndarray       # damping on (omega - 1), machine base
    k6: np.ndarray
    k7: np.ndarray
    k8: np.ndarray
    k9: np.ndarray
    k10: np.ndarray
    k11: np.ndarray
    k12: np.ndarray
    k13: np.ndarray
    k14: np.ndarray
    k15: np.ndarray
    sat: np.ndarray     # (3, n): a, b, c of Sat(E) = a E^2 + b E + c
    active: np.ndarray  # (6, n) bool: state has dynamics
    omega_b: float      # rad/s
    p_share: np.ndarray  # share of the bus's load-flow P and Q this machine takes (PST mac_con 22-23)
    q_share: np.ndarray

    def __post_init__(self):
        # derived constants for the hot path
        object.__setattr__(self, "i2H", 1.0 / (2.0 * self.H))
        object.__setattr__(self, "iTdop", 1.0 / self.Tdop)
        object.__setattr__(self, "iTdopp", 1.0 / self.Tdopp)
        object.__setattr__(self, "iTqop", 1.0 / self.Tqop)
        object.__setattr__(self, "iTqopp", 1.0 / self.Tqopp)
        object.__setattr__(self, "miTqop", -1.0 / self.Tqop)
        object.__setattr__(self, "mra", -self.ra)
        object.__setattr__(self, "k_dq", np.vstack([self.k9, self.k10, self.k14, self.k15]))
        object.__setattr__(self, "all_active", bool(self.active.all()))
        a, b, c = self.sat
        lin = np.allclose(a, 0, atol=1e-12) and np.allclose(b, 1, atol=1e-12) and np.allclose(c, 0, atol=1e-12)
        object.__setattr__(self, "sat_any", not lin)

    @property
    def n(self) -> int:
        return self.mac.size

    @property
    def y_sys(self) -> np.ndarray:
        """Norton admittance on the system base: 1/((ra + j x''d) S_sys/S_m)."""
        return 1.0 / ((self.ra + 1j * self.xdpp) * self.s)


def machine_params(case: Case, bus_idx: dict[int, int]) -> MachineParams:
    m = case.tables["machine"]
    c = lambda name: m[:, col_index("machine", name)].astype(float).copy()  # noqa: E731
    n = m.shape[0]
    xl, ra, xd, xdp, xdpp = c("xl"), c("ra"), c("xd"), c("xdp"), c("xdpp")
    Tdop, Tdopp, xq, xqp, xqpp = c("Tdop"), c("Tdopp"), c("xq"), c("xqp"), c("xqpp")
    Tqop, Tqopp, H, D0, D1 = c("Tqop"), c("Tqopp"), c("H"), c("D0"), c("D1")
    kind = np.where(xd == 0, EM, np.where(xdpp == 0, TRA, SUB))
    sub, em = kind == SUB, kind == EM
    # PST mac_sub data fixes
    xqpp = np.where(sub, xdpp, xqpp)
    Tqop = np.where(Tqop == 0, 999.0, Tqop)
    no_pp = Tqopp == 0
    Tqopp = np.where(no_pp, 999.0, Tqopp)
    xqp = np.where(sub & no_pp, xqpp, xqp)
    # transient and classical: stator reactance x'd on both axes
    xs = np.where(sub, xdpp, xdp)
    xqp_eff = np.where(sub, xqp, xdp)
    xq_eff = np.where(em, xdp, xq)
    xd_eff = np.where(em, xdp, xd)
    with np.errstate(divide="ignore", invalid="ignore"):
        k8 = xdp - xl
        k9 = np.where(sub, (xs - xl) / k8, 1.0)
        k10 = np.where(sub, (xdp - xs) / k8, 0.0)
        k7 = np.where(em, 0.0, (xd_eff - xdp) * k9)
        k6 = np.where(sub, (xd - xdp) * k10 / k8, 0.0)
        k13 = xqp_eff - xl
        k14 = np.where(sub, (xs - xl) / k13, 1.0)
        k15 = np.where(sub, (xqp_eff - xs) / k13, 0.0)
        k12 = np.where(em, 0.0, (xq_eff - xqp_eff) * k14)
        k11 = np.where(sub, (xq - xqp_eff) * k15 / k13, 0.0)
    for arr in (k6, k7, k8, k9, k10, k11, k12, k13, k14, k15):
        arr[~np.isfinite(arr)] = 0.0
    # saturation quadratic through (0.8, 0.8), (1, 1 + S10), (1.2, 1.2(1 + S12))
    Amat = np.array([[0.64, 0.8, 1.0], [1.0, 1.0, 1.0], [1.44, 1.2, 1.0]])
    rhs = np.vstack([0.8 * np.ones(n), 1 + c("S10"), 1.2 * (1 + c("S12"))])
    sat = np.linalg.solve(Amat, rhs)
    active = np.ones((6, n), bool)
    active[3] = sub          # psi_kd
    active[5] = sub          # psi_kq
    active[2] = ~em          # E'q
    active[4] = ~em          # E'd
    D = np.where(sub, D0 + D1, D0)
    psh, qsh = c("p_share"), c("q_share")
    unset = (psh == 0) & (qsh == 0)          # PST mac_indx: 0 and 0 mean the whole bus generation
    psh[unset], qsh[unset] = 1.0, 1.0
    return MachineParams(
        mac=m[:, 0].astype(int), bus=np.array([bus_idx[int(b)] for b in m[:, 1]]), kind=kind,
        s=case.base_mva / c("mbase"), ra=ra, xdpp=xs, xqpp=xs, xd=xd_eff, xdp=xdp, xqp_init=xqp_eff,
        xq_delta=xq_eff, xl=xl, Tdop=np.where(Tdop > 0, Tdop, 1.0), Tdopp=np.where(Tdopp > 0, Tdopp, 1.0),
        Tqop=Tqop, Tqopp=Tqopp, H=H, D=D, k6=k6, k7=k7, k8=k8, k9=k9, k10=k10, k11=k11, k12=k12,
        k13=k13, k14=k14, k15=k15, sat=sat, active=active, omega_b=2 * np.pi * case.freq_hz,
        p_share=psh, q_share=qsh)


@dataclass
class MachineInit:
    x: np.ndarray       # (6, n) states
    vex: np.ndarray     # field voltage E_fd0
    pm: np.ndarray      # mechanical power [pu machine base]
    eterm: np.ndarray   # terminal voltage magnitude
    sat_on: np.ndarray  # quadratic saturation active (E'q0 >= 0.8)


def machine_init(p: MachineParams, Vt: np.ndarray, Pg: np.ndarray, Qg: np.ndarray) -> MachineInit:
    """Equilibrium states from terminal voltage phasors Vt and generation Pg, Qg [pu, system base]."""
    I = np.conj((Pg + 1j * Qg) / Vt) * p.s                # machine base, network frame
    ei = Vt + (p.ra + 1j * p.xq_delta) * I
    delta = np.angle(ei)
    rot = 1j * np.exp(-1j * delta)
    cur = I * rot
    idg, iqg = cur.real, cur.imag
    v = Vt * rot
    ed, eq = v.real, v.imag
    pm = Pg * p.s + p.ra * np.abs(cur) ** 2
    eqra = eq + p.ra * iqg
    edra = -ed - p.ra * idg
    psikd = eqra + p.xl * idg
    eqp = eqra + p.xdp * idg
    psikq = edra + p.xl * iqg
    edp = edra + p.xqp_init * iqg
    sat_on = eqp >= 0.8
    vex = _esat(p, eqp, sat_on) + p.k6 * (eqp - psikd) + p.k7 * idg
    x = np.vstack([delta, np.ones_like(delta), eqp, psikd, edp, psikq])
    return MachineInit(x=x, vex=vex, pm=pm, eterm=np.abs(Vt), sat_on=sat_on)


def _esat(p: MachineParams, e: np.ndarray, sat_on: np.ndarray) -> np.ndarray:
    a, b, c = p.sat
    return np.where(sat_on, (a * e + b) * e + c, e)


def internal_voltage(p: MachineParams, x: np.ndarray):
    """psi''d, psi''q, cos(delta), sin(delta) and the network-frame internal voltage psi (system base)
    from states x (6, n)."""
    psid, psiq, e, psi = rotor_phasors(p, x)
    return psid, psiq, e.real, e.imag, psi


def rotor_phasors(p: MachineParams, x: np.ndarray):
    """psi''d, psi''q, e^{j delta} and psi = (psi''d + j psi''q) e^{j delta} (the hot-path form)."""
    kx = p.k_dq * x[2:6]
    psid = kx[0] + kx[1]
    psiq = kx[2] + kx[3]
    e = np.exp(1j * x[0])
    return psid, psiq, e, e * (psid + 1j * psiq)


@dataclass
class MachineAlgebraic:
    """Algebraic quantities of one evaluation (arrays over machines)."""

    idg: np.ndarray     # d/q currents, machine base
    iqg: np.ndarray
    ed: np.ndarray      # d/q terminal voltage
    eq: np.ndarray
    eterm: np.ndarray   # |V_t|
    pelect: np.ndarray  # P_e, Q_e [pu system base]
    qelect: np.ndarray
    Te: np.ndarray      # electrical torque/power, machine base


def machine_algebraic(p: MachineParams, psid, psiq, e, Ig: np.ndarray) -> MachineAlgebraic:
    """Currents, terminal voltage and powers from psi''d, psi''q, e^{j delta} and the network
    currents Ig. In the rotor frame I e^{-j delta} = i_q - j i_d and V = e_q - j e_d (system base),
    so P + jQ = V conj(I)."""
    Im = Ig * np.conj(e)
    iq_s = Im.real
    id_s = -Im.imag
    idg = id_s * p.s
    iqg = iq_s * p.s
    ed = p.mra * idg - (psiq - p.xqpp * iqg)
    eq = p.mra * iqg + (psid - p.xdpp * idg)
    V = eq - 1j * ed
    S = V * np.conj(Im)
    Te = psid * iqg - psiq * idg
    return MachineAlgebraic(idg, iqg, ed, eq, np.abs(V), S.real, S.imag, Te)


def machine_rhs(p: MachineParams, x: np.ndarray, alg: MachineAlgebraic, vex: np.ndarray,
                pm: np.ndarray, sat_on: np.ndarray, out: np.ndarray) -> None:
    """Write the state derivatives (6, n) into ``out``; inactive states get 0."""
    eqp, psikd, edp, psikq = x[2], x[3], x[4], x[5]
    esat = _esat(p, eqp, sat_on) if p.sat_any else eqp
    dw = x[1] - 1.0
    d_kd = eqp - psikd
    d_kq = edp - psikq
    np.multiply(dw, p.omega_b, out=out[0])
    np.multiply(pm - alg.Te - p.D * dw, p.i2H, out=out[1])
    np.multiply(vex - esat - p.k6 * d_kd - p.k7 * alg.idg, p.iTdop, out=out[2])
    np.multiply(d_kd - p.k8 * alg.idg, p.iTdopp, out=out[3])
    np.multiply(p.k11 * d_kq + edp + p.k12 * alg.iqg, p.miTqop, out=out[4])
    np.multiply(d_kq - p.k13 * alg.iqg, p.iTqopp, out=out[5])
    if not p.all_active:
        out *= p.active


def field_current(p: MachineParams, x: np.ndarray, idg: np.ndarray, sat_on: np.ndarray) -> np.ndarray:
    """PST's ``fldcur`` (the field voltage that holds E'q constant)."""
    return _esat(p, x[2], sat_on) + p.k6 * (x[2] - x[3]) + p.k7 * idg
