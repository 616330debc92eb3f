"""Non-conforming loads (PST nc_load): constant-power, constant-current and constant-impedance parts.

Per retained bus, with load-flow voltage V0 and load S = P + jQ split by the fractions of the load
table: S_P = P fP + j Q fQ (constant power), S_cc = P fIP + j Q fIQ (constant current); the rest is a
constant admittance folded into the network. The current injected into the network is

    I_nc(V) = -conj((S_P + SI |V|) / V),     SI = S_cc / |V0|       for |V| >  0.5 pu
    I_nc(V) = -conj(Ylv) V                                          for |V| <= 0.5 pu

so the constant-current part keeps its magnitude and power factor. Below 0.5 pu the load is a
constant admittance, by one of two rules (``lv_load``):

* ``"pst"`` (PST's nc_load): Ylv = (S_P + S_cc)/|V0|^2, the impedance of the load at its pre-fault
  voltage. At the switch the current jumps: a constant-current load's drops from |SI| to |SI|/(2|V0|)
  (about half), which can make the network solution flip a bus between the two models and fail
  (PST's own run stops there with "NC_LOAD: Newton algorithm not converged").
* ``"continuous"``: Ylv = (S_P + SI Vs)/Vs^2 with Vs = 0.5 pu, the impedance that draws at 0.5 pu
  exactly what the normal characteristic draws there; the load current is continuous in V (only its
  slope changes at the switch).

Per unit, system base.
"""
from __future__ import annotations

import numpy as np

LV_LOAD_MODELS = ("pst", "continuous")
LV_SWITCH = 0.5   # pu: at or below this a non-conforming load is a constant admittance


def low_voltage_admittance(SP: np.ndarray, SI: np.ndarray, V0: np.ndarray, rule: str) -> np.ndarray:
    """Ylv [pu] of each load by ``rule`` (see the module docstring); SP, SI as in :func:`nc_current`,
    V0 the load-flow voltage magnitudes [pu]."""
    if rule == "pst":
        return (SP + SI * V0) / V0 ** 2
    if rule == "continuous":
        return (SP + SI * LV_SWITCH) / LV_SWITCH ** 2
    raise ValueError(f"unknown low-voltage load rule {rule!r} (known: {', '.join(LV_LOAD_MODELS)})")


def nc_current(V: np.ndarray, SP: np.ndarray, SI: np.ndarray, Ylv: np.ndarray, lv: np.ndarray) -> np.ndarray:
    """Injected current of every non-conforming load [pu]; ``lv`` marks buses at or below 0.5 pu."""
    Vm = np.abs(V)
    safe = np.where(Vm > 0, V, 1.0)
    return np.where(lv, -np.conj(Ylv) * V, -np.conj((SP + SI * Vm) / safe))


def nc_jacobian_blocks(V: np.ndarray, SP: np.ndarray, SI: np.ndarray, Ylv: np.ndarray, lv: np.ndarray):
    """Real 2x2 blocks (d11, d12, d21, d22) of dI_nc/dV per bus, V = Vr + j Vi.

    Constant current: I = -conj(SI) V/|V|  ->  -M(conj SI) (1 - u u^T)/|V|
    Constant power:   I = -conj(SP) V/|V|^2 -> -M(conj SP) (1 - 2 u u^T)/|V|^2
    where u = V/|V| and M(c) = [[Re c, -Im c], [Im c, Re c]] is multiplication by c.
    """
    Vm = np.maximum(np.abs(V), 1e-9)
    ur, ui = V.real / Vm, V.imag / Vm
    c = np.conj(SI)
    p11, p12, p22 = 1 - ur * ur, -ur * ui, 1 - ui * ui
    d11 = -(c.real * p11 - c.imag * p12) / Vm
    d12 = -(c.real * p12 - c.imag * p22) / Vm
    d21 = -(c.imag * p11 + c.real * p12) / Vm
    d22 = -(c.imag * p12 + c.real * p22) / Vm
    s = np.conj(SP)
    q11, q12, q22 = 1 - 2 * ur * ur, -2 * ur * ui, 1 - 2 * ui * ui
    Vm2 = Vm * Vm
    d11 = d11 - (s.real * q11 - s.imag * q12) / Vm2
    d12 = d12 - (s.real * q12 - s.imag * q22) / Vm2
    d21 = d21 - (s.imag * q11 + s.real * q12) / Vm2
    d22 = d22 - (s.imag * q12 + s.real * q22) / Vm2
    y = -np.conj(Ylv)
    return (np.where(lv, y.real, d11), np.where(lv, -y.imag, d12),
            np.where(lv, y.imag, d21), np.where(lv, y.real, d22))
