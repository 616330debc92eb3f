"""Induction motor (PST mac_ind: transient model, single cage), with its mechanical load (PST
ind_ldto, mld_con). Motor base (``mva``); voltages in the synchronous (network) frame.

    X_s = x_s + X_m,  X_r = x_r + X_m,  X'_s = x_s + X_m x_r / X_r,  1/T'_0 = omega_b r_r / X_r
    v'_d' = -(i_q (X_s - X'_s) + v'_d)/T'_0 + omega_b s v'_q
    v'_q' =  (i_d (X_s - X'_s) - v'_q)/T'_0 - omega_b s v'_d
    s'    = (T_load - T_e)/(2H),   T_e = v'_d i_d + v'_q i_q,   T_load = f1 s^i1 + f2 (1 - s)^i2
The motor is the internal voltage v' = v'_d + j v'_q behind r_s + j X'_s at its bus; i = i_d + j i_q
is the current it draws (motor base). At the load flow it takes the fraction ``frac`` (PST ind_con
column 15) of its bus's active load; its slip solves P_e(s) = that power (Newton, as PST), its
reactive power at that slip is taken out of the bus load too, and the load coefficients f1, f2 are
scaled so that T_load(s0) = T_e0 (PST). Tables ``motor`` = ind_con (id, bus, mva, rs, xs, Xm, rr,
xr, H, then double-cage rr2, xr2, deep-bar factor, saturation current: unsupported unless 0, col 14
unused, frac) and ``motor_load`` = mld_con (id, bus, f1, i1, f2, i2). States (3, n): vdp, vqp, slip.
A motor with share 0 starts from standstill at t = 0, as PST's mac_ind starts it: slip 1, no rotor
flux (v' = 0: it draws its locked-rotor current V/(r_s + j X'_s) from the first network solution),
none of its bus's load, and its load coefficients as given (unscaled; T_load(1) = f1).
An induction generator (PST mac_igen, the same circuit) is a motor with a negative share of power
(a negative bus load), a negative slip and a constant mechanical torque (i1 = i2 = 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..case import Case, col_index

STATE_NAMES = ("vdp", "vqp", "slip")


@dataclass(frozen=True, eq=False)
class MotorParams:
    id: np.ndarray
    bus: np.ndarray      # bus index
    s: np.ndarray        # S_sys / S_motor
    rs: np.ndarray
    Xsp: np.ndarray      # X'_s
    dX: np.ndarray       # X_s - X'_s
    iT0: np.ndarray      # 1/T'_0 [1/s]
    H: np.ndarray
    frac: np.ndarray
    f1: np.ndarray       # load coefficients (before the initial scaling)
    i1: np.ndarray
    f2: np.ndarray
    i2: np.ndarray
    omega_b: float

    @property
    def n(self) -> int:
        return self.id.size

    @property
    def starting(self) -> np.ndarray:
        """Motors that start from standstill at t = 0 (share 0, PST ind_con column 15)."""
        return self.frac == 0

    def take(self, k: np.ndarray) -> "MotorParams":
        """The motors ``k`` (an index or a mask) alone."""
        return MotorParams(**{f: (v[k] if isinstance(v, np.ndarray) else v) for f, v in self.__dict__.items()})

    @property
    def z_sys(self) -> np.ndarray:
        """Stator impedance r_s + j X'_s on the system base."""
        return (self.rs + 1j * self.Xsp) * self.s


def motor_params(case: Case, bus_idx: dict[int, int]) -> MotorParams:
    a, ld = case.tables["motor"], case.tables["motor_load"]
    c = lambda name: a[:, col_index("motor", name)].astype(float).copy()  # noqa: E731
    xs, Xm, xr, rr = c("xs"), c("Xm"), c("xr"), c("rr")
    Xs, Xr = xs + Xm, xr + Xm
    Xsp = xs + Xm * xr / Xr
    wb = 2 * np.pi * case.freq_hz
    load = {int(r[0]): r for r in ld}
    rows = np.array([load[int(i)] for i in a[:, 0]]) if a.shape[0] else np.zeros((0, 6))
    return MotorParams(id=a[:, 0].astype(int), bus=np.array([bus_idx[int(b)] for b in a[:, 1]], int),
                       s=case.base_mva / c("mva"), rs=c("rs"), Xsp=Xsp, dX=Xs - Xsp, iT0=wb * rr / Xr, H=c("H"),
                       frac=c("frac"), f1=rows[:, 2], i1=rows[:, 3], f2=rows[:, 4], i2=rows[:, 5], omega_b=wb)


def _impedance(p: MotorParams, slip):
    """Motor input impedance (motor base) at slip ``slip``, and its derivative in y = omega_b s T'_0."""
    y = p.omega_b * slip / p.iT0
    den = 1 + y * y
    zr = p.rs + y * p.dX / den
    zi = p.Xsp + p.dX / den
    return y, zr, zi, den


def _running_slip(p: MotorParams, vm2: np.ndarray, P: np.ndarray, names) -> np.ndarray:
    """The slip at which each motor of ``p`` draws P [pu, motor base] at |V|^2 = vm2 (PST's Newton
    on the input impedance). ValueError if it does not converge (PST: 'slip calculation failed') or
    lies outside (0, 1) (below 0 for a generator)."""
    slip = np.where(P < 0, -0.01, 0.01)     # an induction generator (negative load) runs below synchronism
    for _ in range(30):
        y, zr, zi, den = _impedance(p, slip)
        dzr = p.dX * (1 - y * y) / den ** 2
        dzi = -2 * p.dX * y / den ** 2
        zm2 = zr * zr + zi * zi
        pe = vm2 * zr / zm2
        dp = vm2 * (dzr * zm2 - 2 * zr * (dzr * zr + dzi * zi)) / zm2 ** 2
        new = (y - (pe - P) / dp) * p.iT0 / p.omega_b
        done = np.max(np.abs(new - slip)) < 1e-12
        slip = new
        if done:
            break
    else:
        k = int(np.argmax(np.abs(new - slip)))
        raise ValueError(f"{names[k]}: the slip for its load does not converge (PST's mac_ind stops too)")
    bad = ~np.isfinite(slip) | (np.abs(slip) >= 1) | (slip * P <= 0)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"{names[k]}: no running slip in (0, 1) carries its load {P[k] / p.s[k]:.4g} pu "
                         f"(slip {slip[k]:.4g})")
    return slip


def motor_init(p: MotorParams, V: np.ndarray, Pl: np.ndarray, names=None):
    """States (3, n), scaled load coefficients (f1, f2) and the motors' complex power [pu, system
    base] at bus voltages V (complex) and bus active loads Pl [pu]. A running motor is at rest on its
    share of the load; a starting one (:attr:`MotorParams.starting`) is at standstill with no flux,
    takes no power from the bus load and keeps its load coefficients. ValueError if a running
    motor's slip does not converge or carries no load."""
    if p.n == 0:
        return np.zeros((3, 0)), np.zeros(0), np.zeros(0), np.zeros(0, complex)
    names = list(names) if names else [f"motor row {k + 1}" for k in range(p.n)]
    run = ~p.starting
    x = np.zeros((3, p.n))
    x[2] = 1.0                                  # standstill
    f1, f2, S = p.f1.copy(), p.f2.copy(), np.zeros(p.n, complex)
    if np.any(run):
        r = p.take(run)
        Vr = V[run]
        slip = _running_slip(r, np.abs(Vr) ** 2, Pl[run] * r.frac * r.s, [n for n, k in zip(names, run) if k])
        _, zr, zi, _ = _impedance(r, slip)
        i = Vr / (zr + 1j * zi)                 # motor base
        vp = Vr - (r.rs + 1j * r.Xsp) * i
        te = (vp * np.conj(i)).real
        tl = r.f1 * slip ** r.i1 + r.f2 * (1 - slip) ** r.i2
        scale = te / tl
        x[:, run] = np.vstack([vp.real, vp.imag, slip])
        f1[run], f2[run] = r.f1 * scale, r.f2 * scale
        S[run] = Vr * np.conj(i) / r.s          # system base
    return x, f1, f2, S


def _power(b: np.ndarray, e: np.ndarray) -> np.ndarray:
    """b**e as PST's ind_ldto takes it (a negative slip keeps its sign under an odd integer
    exponent: the stiction term f1 s changes sign with s); |b|**e for non-integer exponents, where
    PST's power of a negative number would be complex."""
    odd = (e == np.round(e)) & (np.round(e) % 2 == 1) & (b < 0)
    return np.where(odd, -1.0, 1.0) * np.abs(b) ** e


def flux_eigenvalues(p: MotorParams, slip) -> np.ndarray:
    """Eigenvalue [1/s] of each motor's rotor-flux equation at slip ``slip`` behind a fixed bus
    voltage: d v'/dt = -(v' - j dX i)/T'_0 - j omega_b s v' with i = (V - v')/(r_s + j X'_s), so
    lam = -(1 + j dX/(r_s + j X'_s))/T'_0 - j omega_b s (at standstill about -j omega_b: the
    step limit of a motor start)."""
    return -p.iT0 * (1 + 1j * p.dX / (p.rs + 1j * p.Xsp)) - 1j * p.omega_b * np.asarray(slip, float)


def motor_currents(p: MotorParams, x: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Current each motor draws [pu, motor base] at bus voltages V."""
    return (V - (x[0] + 1j * x[1])) / (p.rs + 1j * p.Xsp)


def motor_step(p: MotorParams, x: np.ndarray, f1, f2, i: np.ndarray, out: np.ndarray) -> None:
    """Derivatives (3, n) into ``out`` for motor currents ``i`` (motor base)."""
    vdp, vqp, s = x
    idm, iqm = i.real, i.imag
    ws = s * p.omega_b
    out[0] = -(iqm * p.dX + vdp) * p.iT0 + vqp * ws
    out[1] = (idm * p.dX - vqp) * p.iT0 - vdp * ws
    tl = f1 * _power(s, p.i1) + f2 * _power(1 - s, p.i2)
    out[2] = (tl - (vdp * idm + vqp * iqm)) / (2 * p.H)
