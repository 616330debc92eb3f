"""Discretization of the continuous small-signal model dx/dt = A x + B u under a piecewise-constant input.

Both methods return (Ad, Bd) with x(k+1) = Ad x(k) + Bd u(k), u held over [k dt, (k+1) dt).

* :func:`zoh` (default) is exact for piecewise-constant inputs at any dt. Use it.
* :func:`euler_substeps` is the paper's form (A = I + delta Ac, B = delta Bc) stepped dt/delta times. Its
  error is O(delta) and it is stable only if delta is well below the fastest time constant
  (|1 + delta lambda| < 1 for every eigenvalue lambda of Ac); kept to reproduce the paper.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from .errors import ShapeError, as_array

__all__ = ["zoh", "euler_substeps", "discretize"]

_INT_TOL = 1e-6  # |dt/delta - round(dt/delta)| allowed, relative to dt/delta


def _check(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, float]:
    A, B = np.asarray(A, dtype=np.float64), np.asarray(B, dtype=np.float64)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ShapeError("A", ("n", "n"), A.shape)
    n = A.shape[0]
    if B.ndim != 2 or B.shape[0] != n:
        raise ShapeError("B", (n, "m"), B.shape)
    A, B = as_array("A", A, A.shape), as_array("B", B, B.shape)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite time [s], got {dt}")
    return A, B, float(dt)


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretization.

    expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]], i.e. Ad = e^{A dt}, Bd = int_0^dt e^{A s} ds B
    (no inversion of A, so singular A such as a double integrator is fine). dt in seconds.
    """
    A, B, dt = _check(A, B, dt)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * dt)
    return E[:n, :n].copy(), E[:n, n:].copy()


def euler_substeps(A: np.ndarray, B: np.ndarray, dt: float, delta: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward Euler with step delta [s], applied N = dt/delta times under a held input.

    F = I + delta A, G = delta B;  Ad = F^N,  Bd = sum_{i<N} F^i G.
    Computed as [[F, G], [0, I]]^N = [[F^N, (sum_{i<N} F^i) G], [0, I]] (O(log N) products).
    dt/delta must be an integer (within 1e-6 relative); needs delta << fastest time constant.
    """
    A, B, dt = _check(A, B, dt)
    if not (np.isfinite(delta) and delta > 0):
        raise ValueError(f"delta must be a positive finite time step [s], got {delta}")
    ratio = dt / delta
    N = int(round(ratio))
    if N < 1 or abs(ratio - N) > _INT_TOL * max(ratio, 1.0):
        raise ValueError(f"dt/delta must be a positive integer: dt={dt}, delta={delta}, dt/delta={ratio:.9g}")
    n, m = B.shape
    M = np.eye(n + m)
    M[:n, :n] += delta * A
    M[:n, n:] = delta * B
    MN = np.linalg.matrix_power(M, N)
    return MN[:n, :n].copy(), MN[:n, n:].copy()


def discretize(A: np.ndarray, B: np.ndarray, dt: float, method: str = "zoh",
               delta: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) by ``method`` "zoh" (exact, default) or "euler" (paper's form; needs ``delta`` [s])."""
    if method == "zoh":
        if delta is not None:
            raise ValueError("delta is only used with method='euler'")
        return zoh(A, B, dt)
    if method == "euler":
        if delta is None:
            raise ValueError("method='euler' needs the Euler step delta [s]")
        return euler_substeps(A, B, dt, delta)
    raise ValueError(f"unknown discretization method {method!r}; use 'zoh' or 'euler'")
