"""Performance figures of a run: cost integrals and the damping of the tie-line oscillation."""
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


def matrix_pencil(y: np.ndarray, dt: float, tol: float = 1e-3, max_modes: int = 20):
    """Matrix-pencil fit y[k] ~ sum_i a_i z_i^k. Returns (lambda, amplitude) with lambda = ln(z)/dt."""
    y = np.asarray(y, float)
    N = y.size
    L = N // 2
    Y = np.array([y[i:i + L + 1] for i in range(N - L)])
    U, s, Vh = np.linalg.svd(Y, full_matrices=False)
    M = int(min(max_modes, max(1, np.sum(s > tol * s[0]))))
    V = Vh[:M].conj().T
    V1, V2 = V[:-1], V[1:]
    z = np.linalg.eigvals(np.linalg.pinv(V1) @ V2)
    lam = np.log(z.astype(complex)) / dt
    Z = np.vander(z, N, increasing=True).T
    a = np.linalg.lstsq(Z, y.astype(complex), rcond=None)[0]
    return lam, a


def dominant_damping(t: np.ndarray, y: np.ndarray, t0: float, fmin: float = 0.1, fmax: float = 2.0,
                     fs: float = 20.0) -> tuple[float, float]:
    """Damping ratio and frequency [Hz] of the largest oscillation in y after t0 (matrix pencil on a
    detrended signal resampled at fs). Returns (nan, nan) if there is no oscillation in the band."""
    m = t >= t0
    if m.sum() < 20:
        return float("nan"), float("nan")
    tt = np.arange(t0, t[-1], 1.0 / fs)
    if tt.size < 20:
        return float("nan"), float("nan")
    yy = np.interp(tt, t, y)
    yy = yy - yy[-1]
    if np.max(np.abs(yy)) < 1e-9:
        return float("nan"), float("nan")
    lam, a = matrix_pencil(yy, 1.0 / fs)
    f = np.abs(lam.imag) / (2 * np.pi)
    band = (f >= fmin) & (f <= fmax) & (lam.imag > 0)
    if not band.any():
        return float("nan"), float("nan")
    k = np.flatnonzero(band)[np.argmax(np.abs(a[band]))]
    zeta = -lam[k].real / abs(lam[k])
    return float(zeta), float(f[k])
