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


def estimation_errors(t_est, delta_est, omega_est, t_true, delta_true, omega_true, weights, t0: float) -> dict:
    """RMS errors of estimated rotor angles and speeds (arrays (times, units)) against the true ones,
    over the estimate's instants t >= t0 that the truth also has (within 1e-6 s). Angles relative to
    the units' own centre of inertia (``weights``: H S of each unit), so that a common angle offset is
    not an error. Returns angle_rmse_deg, speed_rmse_pu, angle_max_deg, speed_max_pu, samples."""
    t_est, t_true = np.asarray(t_est, float), np.asarray(t_true, float)
    k = np.searchsorted(t_true, t_est - 1e-6)
    k = np.clip(k, 0, max(len(t_true) - 1, 0))
    ok = (t_est >= t0 - 1e-9) & (np.abs(t_true[k] - t_est) < 1e-6) if len(t_true) else np.zeros(len(t_est), bool)
    if not ok.any():
        return {"angle_rmse_deg": None, "speed_rmse_pu": None, "angle_max_deg": None, "speed_max_pu": None,
                "samples": 0}
    w = np.asarray(weights, float) / np.sum(weights)

    def rel(d):
        return d - (d @ w)[:, None]
    ea = rel(np.asarray(delta_est)[ok]) - rel(np.asarray(delta_true)[k[ok]])
    ew = np.asarray(omega_est)[ok] - np.asarray(omega_true)[k[ok]]
    return {"angle_rmse_deg": float(np.degrees(np.sqrt(np.mean(ea ** 2)))),
            "speed_rmse_pu": float(np.sqrt(np.mean(ew ** 2))),
            "angle_max_deg": float(np.degrees(np.max(np.abs(ea)))), "speed_max_pu": float(np.max(np.abs(ew))),
            "samples": int(ok.sum())}


#: the state estimator's counters carried with its estimates (area_controller.dse.AreaDSE.stats)
ESTIMATOR_COUNTERS = ("frames", "updates", "skipped", "rejected", "reinit", "repairs")


def estimate_table(dse, start: int = 0) -> tuple[tuple[str, ...], np.ndarray]:
    """Columns and rows of an area's state estimates from history entry ``start`` on: t [s],
    delta_G<i> [rad], omega_G<i> [pu] of its units, then its counters as they stand (the
    ``est/<area>`` Trace of a distributed run; ``estimation_entry`` reads it back)."""
    cols = (("t",) + tuple(f"delta_G{g}" for g in dse.gens) + tuple(f"omega_G{g}" for g in dse.gens)
            + ESTIMATOR_COUNTERS)
    h = dse.history[start:]
    if not h:
        return cols, np.zeros((0, len(cols)))
    c = np.array([dse.stats[k] for k in ESTIMATOR_COUNTERS], float)
    rows = np.array([np.concatenate([[t], d, w, c]) for t, d, w in h])
    return cols, rows


def estimation_entry(cols, rows: np.ndarray, truth: dict[str, np.ndarray], weights: dict[int, float],
                     t0: float) -> dict:
    """summary.json's ``estimation.<area>``: the RMS errors of :func:`estimation_errors` of the
    estimates (``cols``, ``rows`` as :func:`estimate_table` gives them) against the truth (columns t,
    delta_G<i>, omega_G<i> of the plant's time series) from t0 on, and the estimator's last counters.
    ``weights``: H S per generator number (the units' centre of inertia)."""
    ix = {c: i for i, c in enumerate(cols)}
    gens = [int(c[7:]) for c in cols if c.startswith("delta_G")]
    e = estimation_errors(rows[:, 0], rows[:, [ix[f"delta_G{g}"] for g in gens]],
                          rows[:, [ix[f"omega_G{g}"] for g in gens]], truth["t"],
                          np.column_stack([truth[f"delta_G{g}"] for g in gens]),
                          np.column_stack([truth[f"omega_G{g}"] for g in gens]), [weights[g] for g in gens], t0)
    last = rows[-1] if len(rows) else np.zeros(len(cols))
    return {**e, **{k: int(last[ix[k]]) for k in ESTIMATOR_COUNTERS if k in ix}}
