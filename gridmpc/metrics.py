"""Performance figures of a run: cost integrals (the modes: :mod:`gridmpc.measured_modes`)."""
from __future__ import annotations

import numpy as np


def integral(t: np.ndarray, f: np.ndarray, t0: float) -> float:
    """Trapezoidal integral of f over [t0, t_end] (samples before t0 ignored, t0 interpolated)."""
    m = t >= t0
    if not m.any():
        return 0.0
    tt, ff = t[m], f[m]
    if tt[0] > t0 and np.any(~m):
        k = np.flatnonzero(~m)[-1]
        f0 = np.interp(t0, t[k:k + 2], f[k:k + 2])
        tt, ff = np.r_[t0, tt], np.r_[f0, ff]
    if tt.size < 2:
        return 0.0
    return float(np.trapezoid(ff, tt))


def j_omega(t, omega, t0) -> float:
    """J_omega = integral of sum_i (omega_i - 1)^2 dt from t0 [pu^2 s]."""
    return integral(t, np.sum((omega - 1.0) ** 2, axis=1), t0)


def j_osc(t, omega, t0, inertia=None) -> float:
    """J_osc = integral of sum_i (omega_i - omega_coi)^2 dt from t0 [pu^2 s]: J_omega without the
    common frequency, omega_coi = sum M_i omega_i / sum M_i (``inertia`` M_i, equal by default).
    What a damping controller acts on; after a load or generation change J_omega is mostly the
    steady frequency offset the governors leave, which only the frequency control can remove."""
    omega = np.asarray(omega, float)
    w = np.ones(omega.shape[1]) if inertia is None else np.asarray(inertia, float)
    coi = omega @ (w / w.sum())
    return integral(t, np.sum((omega - coi[:, None]) ** 2, axis=1), t0)


def j_tie(t, p, t0) -> float:
    """J_tie = integral of (P - P(0))^2 dt from t0 [pu^2 s]."""
    return integral(t, (p - p[0]) ** 2, t0)



def tie_column(cols) -> str:
    """The timeseries column J_tie is measured on: the first monitored line's active power (the
    case's first monitored line; P_1_2 on the NETS-NYPS cases)."""
    for c in cols:
        if c.startswith("P_") and f"Q_{c[2:]}" in cols:
            return c
    raise KeyError("no monitored line in the time series: J_tie needs one")
