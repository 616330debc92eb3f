"""A square-root unscented Kalman filter, batched: B independent filters of the same dimensions
advanced together (one per generating unit), with no Python loop over the batch.

Sigma points are van der Merwe's scaled set (``alpha``, ``beta``, ``kappa``; lambda = alpha^2 (n +
kappa) - n): x, x +- sqrt(n + lambda) S[:, i], with S the lower-triangular Cholesky factor of the
covariance P = S S^T (the rows of scipy's upper factor, as filterpy uses). The filter keeps S, never
P (van der Merwe and Wan, "The square-root unscented Kalman filter for state and parameter
estimation", ICASSP 2001): the predicted and innovation factors come from a QR decomposition of the
weighted deviations stacked on the noise factor, the zeroth point (whose covariance weight may be
negative) by a rank-1 Cholesky downdate, the posterior by one QR of the deviations corrected by the
gain stacked on K times the measurement noise factor (the square-root, Joseph-type form). So P
stays symmetric positive semidefinite by construction; a downdate that loses definiteness
(rounding, in a case that is near singular) falls back to the Cholesky factor of the symmetrised
P - U U^T with a small diagonal floor, and is counted in ``SRUKF.repairs``.

Additive process noise Q and measurement noise R (given as lower Cholesky factors, per filter).
The measurement update draws its sigma points from the predicted mean and factor (Q included), so
that on a linear model the filter is exactly the Kalman filter; filterpy's
``UnscentedKalmanFilter`` reuses the propagated points instead (its update then misses Q in the
cross-covariance), which the cross-check test aligns by redrawing them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SigmaWeights:
    """Weights of the scaled sigma-point set for dimension n."""

    n: int
    alpha: float = 1.0
    beta: float = 2.0
    kappa: float = 0.0

    def __post_init__(self):
        n, a, k = self.n, self.alpha, self.kappa
        if n < 1 or not (a > 0) or n + k <= 0:
            raise ValueError(f"sigma points need n >= 1, alpha > 0 and n + kappa > 0 (n={n}, alpha={a}, kappa={k})")
        lam = a * a * (n + k) - n
        wm = np.full(2 * n + 1, 0.5 / (n + lam))
        wc = wm.copy()
        wm[0] = lam / (n + lam)
        wc[0] = lam / (n + lam) + (1.0 - a * a + self.beta)
        object.__setattr__(self, "lam", lam)
        object.__setattr__(self, "c", float(np.sqrt(n + lam)))
        object.__setattr__(self, "wm", wm)
        object.__setattr__(self, "wc", wc)
        object.__setattr__(self, "sqrt_wc", np.sqrt(np.abs(wc[1:])))   # all equal, positive


def sigma_points(w: SigmaWeights, x: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(B, 2n+1, n) sigma points of means x (B, n) and lower factors S (B, n, n)."""
    cS = w.c * np.swapaxes(S, 1, 2)               # row i = c * column i of S
    return np.concatenate([x[:, None, :], x[:, None, :] + cS, x[:, None, :] - cS], axis=1)


def tria(A: np.ndarray) -> np.ndarray:
    """Lower-triangular L (B, n, n) with L L^T = A^T A for A (B, m, n), m >= n, diagonal >= 0."""
    R = np.linalg.qr(A, mode="r")
    L = np.swapaxes(R, 1, 2)
    d = np.sign(np.diagonal(L, axis1=1, axis2=2))
    d = np.where(d == 0, 1.0, d)
    return L * d[:, None, :]


def cholupdate(L: np.ndarray, U: np.ndarray, sign: float) -> tuple[np.ndarray, np.ndarray]:
    """L' with L' L'^T = L L^T + sign U U^T, for L (B, n, n) lower and U (B, n, k); sign +1 or -1.

    Returns (L', ok) with ok (B,) False where a downdate lost definiteness (those L' are invalid).
    Vectorised over B: loops over the k columns and n rows only."""
    L = L.copy()
    U = np.array(U, dtype=float, copy=True)
    B, n, k = U.shape
    ok = np.ones(B, bool)
    for j in range(k):
        x = U[:, :, j]
        for i in range(n):
            Lii = L[:, i, i]
            r2 = Lii * Lii + sign * x[:, i] * x[:, i]
            bad = ~(r2 > 0)
            ok &= ~bad
            r = np.sqrt(np.where(bad, Lii * Lii + 1e-300, r2))
            safe = np.where(Lii == 0, 1e-300, Lii)
            c = r / safe
            s = x[:, i] / safe
            L[:, i, i] = r
            if i + 1 < n:
                col = (L[:, i + 1:, i] + sign * s[:, None] * x[:, i + 1:]) / c[:, None]
                x[:, i + 1:] = c[:, None] * x[:, i + 1:] - s[:, None] * col
                L[:, i + 1:, i] = col
    return L, ok


def _repair(S: np.ndarray, U: np.ndarray, sign: float, floor: float) -> np.ndarray:
    """Cholesky factor of the symmetrised S S^T + sign U U^T, eigenvalues floored (fallback path)."""
    P = S @ np.swapaxes(S, 1, 2) + sign * U @ np.swapaxes(U, 1, 2)
    P = 0.5 * (P + np.swapaxes(P, 1, 2))
    lam, V = np.linalg.eigh(P)
    lam = np.maximum(lam, floor)
    return tria(np.sqrt(lam)[:, :, None] * np.swapaxes(V, 1, 2))


class SRUKF:
    """B square-root UKFs of dimension n with m measurements each. State: ``x`` (B, n), ``S`` (B, n, n)."""

    def __init__(self, n: int, m: int, B: int, weights: SigmaWeights | None = None, floor: float = 1e-18):
        self.n, self.m, self.B = n, m, B
        self.w = weights or SigmaWeights(n)
        if self.w.n != n:
            raise ValueError(f"sigma weights are for n={self.w.n}, the filter has n={n}")
        self.x = np.zeros((B, n))
        self.S = np.tile(np.eye(n), (B, 1, 1))
        self.floor = floor
        self.repairs = 0

    def set(self, x: np.ndarray, S: np.ndarray, idx=slice(None)) -> None:
        self.x[idx] = x
        self.S[idx] = S

    @property
    def P(self) -> np.ndarray:
        return self.S @ np.swapaxes(self.S, 1, 2)

    def _mean_factor(self, Y: np.ndarray, Sn: np.ndarray):
        """Weighted mean (B, d), deviations (B, 2n+1, d) and lower factor (B, d, d) of points Y with
        additive noise factor Sn (B, d, d)."""
        w = self.w
        mean = np.einsum("i,bid->bd", w.wm, Y)
        D = Y - mean[:, None, :]
        return mean, D, self._factor(D, Sn)

    def _factor(self, D: np.ndarray, Sn: np.ndarray) -> np.ndarray:
        """Lower factor of sum_i wc_i D_i D_i^T + Sn Sn^T: one QR when every weight is >= 0, else the
        zeroth point by a rank-1 downdate."""
        w = self.w
        w0 = w.wc[0]
        if w0 >= 0:
            A = np.concatenate([np.sqrt(w0) * D[:, :1, :], w.sqrt_wc[0] * D[:, 1:, :], np.swapaxes(Sn, 1, 2)], axis=1)
            return tria(A)
        A = np.concatenate([w.sqrt_wc[0] * D[:, 1:, :], np.swapaxes(Sn, 1, 2)], axis=1)
        L = tria(A)
        u = (np.sqrt(-w0) * D[:, 0, :])[:, :, None]
        L2, ok = cholupdate(L, u, -1.0)
        if not ok.all():
            self.repairs += int((~ok).sum())
            L2[~ok] = _repair(L[~ok], u[~ok], -1.0, self.floor)
        return L2

    def predict(self, fx, Sq: np.ndarray, idx=slice(None)) -> None:
        """Propagate filters ``idx`` through fx: (b, 2n+1, n) sigma points -> same shape (the
        process model over the step), then add the process noise of lower factor Sq (b, n, n)."""
        X = sigma_points(self.w, self.x[idx], self.S[idx])
        Y = fx(X)
        x, _D, S = self._mean_factor(Y, Sq)
        self.x[idx], self.S[idx] = x, S

    def innovation(self, hx, Sr: np.ndarray, z: np.ndarray, idx=slice(None)):
        """Innovation of measurements z (b, m) of filters ``idx`` (sigma points drawn from x, S):
        returns a tuple for :meth:`correct` whose last element is the normalised innovation squared
        nis (b,) = nu^T Pzz^-1 nu."""
        Y = sigma_points(self.w, self.x[idx], self.S[idx])
        D = Y - self.x[idx][:, None, :]
        Z = hx(Y)
        w = self.w
        if self.m <= 2 and w.wc[0] >= 0:
            # Pzz is used only through its inverse: for one or two measurements and non-negative
            # weights (no cancellation) it is formed and inverted in closed form, cheaper than a QR
            zp = np.einsum("i,bid->bd", w.wm, Z)
            Dz = Z - zp[:, None, :]
            Pzz = np.einsum("i,bim,bik->bmk", w.wc, Dz, Dz) + Sr @ np.swapaxes(Sr, 1, 2)
            Pzz_inv = _inv_sym(Pzz)
        else:
            zp, Dz, Sz = self._mean_factor(Z, Sr)
            Pzz_inv = _inv_lower_gram(Sz)
        Pxz = np.einsum("i,bin,bim->bnm", w.wc, D, Dz)
        nu = z - zp
        nis = np.einsum("bm,bmk,bk->b", nu, Pzz_inv, nu)
        return nu, D, Dz, Sr, Pxz @ Pzz_inv, nis

    def correct(self, inn, idx) -> None:
        """Posterior of filters ``idx`` (integer indices; the innovation ``inn`` must be of all
        filters): x += K nu; S from one QR of the weighted deviations
        sqrt(wc_i) (D_i - K Dz_i) stacked on (K Sr)^T, i.e. the square-root (Joseph-type) form
        P = sum_i wc_i (D_i - K Dz_i)(D_i - K Dz_i)^T + K R K^T, positive semidefinite by construction."""
        nu, D, Dz, Sr, K, _nis = inn
        if not isinstance(idx, np.ndarray):
            idx = np.arange(self.B)[idx]
        if D.shape[0] != self.B:
            raise ValueError("correct needs the innovation of every filter")
        rows = idx
        K = K[rows]
        self.x[idx] = self.x[idx] + np.einsum("bnm,bm->bn", K, nu[rows])
        E = D[rows] - np.einsum("bnm,bim->bin", K, Dz[rows])
        self.S[idx] = self._factor(E, K @ Sr[rows])


def _inv_sym(P: np.ndarray) -> np.ndarray:
    """Inverse of symmetric positive definite P (B, m, m), m <= 2, in closed form."""
    if P.shape[1] == 1:
        return 1.0 / P
    a, b, d = P[:, 0, 0], 0.5 * (P[:, 0, 1] + P[:, 1, 0]), P[:, 1, 1]
    idet = 1.0 / (a * d - b * b)
    out = np.empty_like(P)
    out[:, 0, 0] = d * idet
    out[:, 0, 1] = out[:, 1, 0] = -b * idet
    out[:, 1, 1] = a * idet
    return out


def _inv_lower_gram(L: np.ndarray) -> np.ndarray:
    """(L L^T)^-1 for lower-triangular L (B, m, m); closed form for m <= 2."""
    m = L.shape[1]
    if m == 1:
        return 1.0 / (L * L)
    if m == 2:
        a, c, d = L[:, 0, 0], L[:, 1, 0], L[:, 1, 1]
        # L^-1 = [[1/a, 0], [-c/(a d), 1/d]]; (L L^T)^-1 = L^-T L^-1
        ia, id_, off = 1.0 / a, 1.0 / d, -c / (a * d)
        out = np.empty_like(L)
        out[:, 0, 0] = ia * ia + off * off
        out[:, 0, 1] = out[:, 1, 0] = off * id_
        out[:, 1, 1] = id_ * id_
        return out
    Li = np.linalg.inv(L)
    return np.swapaxes(Li, 1, 2) @ Li
