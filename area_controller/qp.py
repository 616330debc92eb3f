"""The MPC quadratic program in condensed form, solved by PIQP (dense), set up once per model.

With Z = Px x0 + Pu U + d (prediction.py; d a known additive output offset) the cost is

    J(U) = sum_{i=1..Hp} (z_i - r_i)' Q (z_i - r_i)  +  sum_{j<Hu} u_j' R u_j
         + sum_{j<Hu} (u_j - u_{j-1})' Rd (u_j - u_{j-1})   (u_{-1} = u_prev)
         + sum_e (Px_e x0 + Pu_e U)' Q_e (Px_e x0 + Pu_e U)  (extra terms, e.g. tie-line power)
         = U' H U + 2 g' U + const,

    s.t.  u_min <= u_j <= u_max  (every move),   z_min <= Cc z_i <= z_max  (every step, optional).

H is fixed; g = Kx x0 + Kw (d - r) + Ku u_prev is linear in the data, so a solve only updates PIQP's
linear term c and, with output constraints, the bounds h_l, h_u (they depend on x0 and d).

Scaling. PIQP sees V = U / s_u (per input) and the objective J / s_z^2:
    min 1/2 V' P V + c' V,  P = (2/s_z^2) S H S + eps I,  c = (2/s_z^2) S g,  S = diag(s_u).
Default s_u = max(|u_min|, |u_max|) per input (scaled bounds +-1); default s_z makes max diag(P) = 1
(speed deviations are ~1e-3 pu, so the raw H is ~1e-6 and PIQP's absolute tolerances would be meaningless).
Each output-constraint row is divided by its norm. The unscaled optimum does not depend on the scales.
"""
from __future__ import annotations

import time
import math
from typing import Any, Sequence

import numpy as np
import piqp
from scipy.linalg import cho_factor, cho_solve, eigvalsh

from .errors import MPCError, QPSolveError, ShapeError, as_array
from .prediction import Prediction

__all__ = ["MPCQP", "QPResult"]

_BOUND_TOL = 1e-6  # allowed bound violation of the solver's x, in scaled units, before clipping


class QPResult:
    """One MPC solve. Inputs in the model's input units, outputs in its output units.

    ``Z`` (predicted outputs Px x0 + Pu U + d) and ``cost`` (J(U), unscaled, without the
    regularization) are computed when first read: a controller applies ``u0`` and needs neither.
    """

    __slots__ = ("U", "u0", "status", "iterations", "solve_time_s", "_qp", "_data", "_Z", "_cost")

    def __init__(self, U: np.ndarray, u0: np.ndarray, status: Any, iterations: int, solve_time_s: float,
                 qp: "MPCQP", data: tuple):
        self.U, self.u0 = U, u0              # (Hu*nu,) optimal moves clipped into bounds; (nu,) first move
        self.status, self.iterations = status, iterations   # piqp.Status, interior-point iterations
        self.solve_time_s = solve_time_s     # update + solve wall time [s]
        self._qp, self._data = qp, data      # (x0, r, d, u_prev) of the solve
        self._Z = self._cost = None

    @property
    def Z(self) -> np.ndarray:
        """(Hp*nz,) predicted outputs Px x0 + Pu U + d."""
        if self._Z is None:
            x0, _, d, _ = self._data
            self._Z = self._qp._predict(x0, self.U, d)
        return self._Z

    @property
    def cost(self) -> float:
        """J(U) of the module docstring, unscaled, without the regularization."""
        if self._cost is None:
            x0, r, _, u_prev = self._data
            self._cost = self._qp._cost(x0, self.U, self.Z, r, u_prev)
        return self._cost


def _weight(name: str, W: Any, n: int) -> np.ndarray:
    """Symmetric PSD (n, n) weight from a scalar, a diagonal (n,) or a matrix (symmetric part used)."""
    W = np.asarray(W, dtype=np.float64)
    if W.ndim == 0:
        W = np.full(n, float(W))
    if W.ndim == 1:
        W = np.diag(as_array(name, W, (n,)))
    else:
        W = as_array(name, W, (n, n))
        W = 0.5 * (W + W.T)
    lam = eigvalsh(W)
    if lam.min() < -1e-12 * max(np.abs(lam).max(), 1e-300):
        raise MPCError(f"{name} is not positive semidefinite (smallest eigenvalue {lam.min():.3g})")
    return W


def _bound(name: str, b: Any, n: int) -> np.ndarray:
    """(n,) bound from a scalar or an array; +-inf allowed, NaN not."""
    b = np.asarray(b, dtype=np.float64)
    b = np.full(n, float(b)) if b.ndim == 0 else as_array(name, b, (n,), finite=False)
    if np.isnan(b).any():
        raise MPCError(f"{name}: contains NaN")
    return b


def _scale(name: str, s: Any, n: int) -> np.ndarray:
    s = np.asarray(s, dtype=np.float64)
    s = np.full(n, float(s)) if s.ndim == 0 else as_array(name, s, (n,))
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise MPCError(f"{name}: scales must be positive and finite")
    return s


class MPCQP:
    """Condensed MPC QP (module docstring) with a PIQP DenseSolver set up once.

    Args:
        prediction: from :func:`condense`.
        Q: output weight, (nz, nz), (nz,) diagonal or scalar.
        R: input weight on each move, (nu, nu), (nu,) or scalar; default 0 (the paper's cost).
        u_min, u_max: input bounds, scalars or (nu,), +-inf allowed.
        z_cons: (Cc (nc, nz), z_min, z_max) with z_min <= Cc z(k+i) <= z_max for i = 1..Hp.
        extra: [((Px_e (ne, nx), Pu_e (ne, Hu*nu)), Q_e (ne, ne) or (ne,)), ...] extra quadratic terms.
        R_delta: move-rate weight on u_j - u_{j-1} (u_{-1} = ``u_prev`` of :meth:`solve`); default none.
        s_z: objective scale (J / s_z^2 goes to the solver); default: max diag of the scaled Hessian = 1.
        s_u: input scales, scalar or (nu,); default from the bounds (scaled bounds +-1).
        reg_rel: regularization threshold, see below.
        eps_abs, eps_rel, max_iter: PIQP settings (scaled problem; also its duality-gap tolerances).
            Default eps_abs = 1e-6 / cond(P) within [1e-12, 1e-8] (the solver's V error, about
            eps_abs * cond(P), stays near 1e-6 of the input range), eps_rel = eps_abs / 10; a
            well-conditioned P (the paper's cases: cond < 100) gets PIQP's own defaults 1e-8 / 1e-9.
            On paper70 the closed loop's J_omega is then the same to 7 digits as with 1e-12 (and to 4
            digits down to 1e-6) for every scheme, at 3.7-3.9 interior-point iterations per solve
            instead of 5.7-5.9 (``benchmarks/qp_speed.py``).

    Regularization: with R = 0 (the paper) H = Pu' Qbar Pu is singular whenever Hp*nz < Hu*nu or an input
    direction does not reach the penalized outputs, and nearly singular for weakly observable moves. The
    optimum is then not unique: the closed form has no Cholesky factor and the interior-point iterates
    drift along flat directions. If lambda_min(P) < reg_rel * lambda_max(P), the smallest ridge that
    restores lambda_min = reg_rel * lambda_max is added: eps = reg_rel * lambda_max - lambda_min (scaled
    units, attribute ``reg_eps``; 0 if H is well conditioned). This bounds cond(P) by ~1/reg_rel = 1e8,
    picks the optimum of smallest scaled norm along flat directions, and changes the scaled objective by
    at most eps/2 |V|^2 <= eps/2 Hu nu (|V| <= 1 with the default s_u). Accuracy: the solver's U error is
    about its residual (eps_abs) / lambda_min(P): with eps_abs = 1e-12, ~1e-9 when cond(P) <= 1e6, up
    to ~1e-4 (scaled) when cond(P) reaches 1e8 and U is small, in directions that barely change J (the
    default 1e-8 gives ~1e-5 at cond 1e6: the paper's cases have cond(P) < 100); raise reg_rel (e.g.
    1e-6) if smoother moves matter more than the last digits of J, lower eps_abs for a reference solve.
    """

    def __init__(self, prediction: Prediction, Q: Any, R: Any = None, u_min: Any = -np.inf,
                 u_max: Any = np.inf, *, z_cons: tuple | None = None,
                 extra: Sequence[tuple] = (), R_delta: Any = None, s_z: float | None = None,
                 s_u: Any = None, reg_rel: float = 1e-8, eps_abs: float | None = None,
                 eps_rel: float | None = None,
                 max_iter: int = 100):
        t0 = time.perf_counter()
        p = self.pred = prediction
        nu, nz, Hp, Hu, m = p.nu, p.nz, p.Hp, p.Hu, p.n_var
        self.Q = _weight("Q", Q, nz)
        self.R = _weight("R", 0.0 if R is None else R, nu)
        self.R_delta = None if R_delta is None else _weight("R_delta", R_delta, nu)
        self.u_min, self.u_max = _bound("u_min", u_min, nu), _bound("u_max", u_max, nu)
        if (self.u_min > self.u_max).any():
            raise MPCError("u_min > u_max for some input")
        self.extra = [self._check_extra(k, e) for k, e in enumerate(extra)]

        H, Kx, Kw, Ku = self._hessian_and_gradient_maps()
        self.H = H                                              # unscaled, J = U'HU + 2g'U + c0

        self.s_u = self._default_s_u() if s_u is None else _scale("s_u", s_u, nu)
        S = np.tile(self.s_u, Hu)
        self._S = S
        Hs = S[:, None] * H * S[None, :]
        if s_z is None:
            dmax = 2.0 * np.diag(Hs).max()
            if not dmax > 0:
                raise MPCError("the Hessian is zero: no weighted output or input depends on U")
            s_z = np.sqrt(dmax)
        self.s_z = float(_scale("s_z", s_z, 1)[0])
        k = 2.0 / self.s_z**2
        self.P, self.reg_eps, self.cond = self._regularize(k * Hs, reg_rel)
        self._chol = cho_factor(self.P)
        self._Kx, self._Kw, self._Ku = k * S[:, None] * Kx, k * S[:, None] * Kw, k * S[:, None] * Ku
        stack = np.tile(np.eye(nz), (Hp, 1))                     # (Hp*nz, nz): constant over the horizon
        self._Kw1 = self._Kw @ stack

        self.G = None
        if z_cons is not None:
            self._setup_output_constraints(z_cons, stack)
        self._U_lo, self._U_hi = np.tile(self.u_min, Hu), np.tile(self.u_max, Hu)
        self._x_l, self._x_u = self._U_lo / S, self._U_hi / S

        s = self._solver = piqp.DenseSolver()
        s.settings.verbose = False
        if eps_abs is None:
            eps_abs = min(1e-8, max(1e-12, 1e-6 / self.cond))
        eps_rel = eps_abs / 10 if eps_rel is None else eps_rel
        self.eps_abs, self.eps_rel = float(eps_abs), float(eps_rel)
        s.settings.eps_abs, s.settings.eps_rel, s.settings.max_iter = eps_abs, eps_rel, int(max_iter)
        s.settings.eps_duality_gap_abs, s.settings.eps_duality_gap_rel = eps_abs, eps_rel
        self._c = np.zeros(m)
        self._h = (None, None) if self.G is None else (self._zmin_s.copy(), self._zmax_s.copy())
        s.setup(self.P, self._c, A=None, b=None, G=self.G, h_l=self._h[0], h_u=self._h[1],
                x_l=self._x_l, x_u=self._x_u)
        self._m_shape, self._nu = (m,), nu
        self._arg_shapes = ((p.nx,), ((nz,), (Hp * nz,)), (nu,))
        self.iterations = 0     # interior-point iterations over all solves
        self.solves = 0         # successful solves
        self.setup_time_s = time.perf_counter() - t0

    # ----------------------------------------------------------------------------------- construction
    def _check_extra(self, k: int, term: tuple) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        try:
            (Px_e, Pu_e), Q_e = term
        except (TypeError, ValueError):
            raise MPCError(f"extra[{k}] must be ((Px_e, Pu_e), Q_e)") from None
        Pu_e = np.asarray(Pu_e, dtype=np.float64)
        ne = Pu_e.shape[0] if Pu_e.ndim == 2 else "ne"
        Pu_e = as_array(f"extra[{k}] Pu_e", Pu_e, (ne, self.pred.n_var))
        Px_e = as_array(f"extra[{k}] Px_e", Px_e, (ne, self.pred.nx))
        return Px_e, Pu_e, _weight(f"extra[{k}] Q_e", Q_e, ne)

    def _hessian_and_gradient_maps(self):
        """H and g = Kx x0 + Kw (d - r) + Ku u_prev, all unscaled."""
        p, Hu, nu = self.pred, self.pred.Hu, self.pred.nu
        QPu = np.kron(np.eye(p.Hp), self.Q) @ p.Pu             # Qbar Pu
        H = p.Pu.T @ QPu + np.kron(np.eye(Hu), self.R)
        Kx, Kw = QPu.T @ p.Px, QPu.T
        Ku = np.zeros((Hu * nu, nu))
        if self.R_delta is not None:
            D = np.eye(Hu * nu) - np.eye(Hu * nu, k=-nu)        # D U - E u_prev = [u_j - u_{j-1}]
            RdD = np.kron(np.eye(Hu), self.R_delta) @ D
            H = H + D.T @ RdD
            Ku = -RdD.T[:, :nu]                                  # -D' Rdbar E
        for Px_e, Pu_e, Q_e in self.extra:
            QePu = Q_e @ Pu_e
            H, Kx = H + Pu_e.T @ QePu, Kx + QePu.T @ Px_e
        return 0.5 * (H + H.T), Kx, Kw, Ku

    def _default_s_u(self) -> np.ndarray:
        lo = np.where(np.isfinite(self.u_min), np.abs(self.u_min), 0.0)
        hi = np.where(np.isfinite(self.u_max), np.abs(self.u_max), 0.0)
        s = np.maximum(lo, hi)
        return np.where(s > 0, s, 1.0)

    @staticmethod
    def _regularize(P: np.ndarray, reg_rel: float) -> tuple[np.ndarray, float, float]:
        """P + eps I with the smallest eps >= 0 giving lambda_min >= reg_rel lambda_max; (P, eps, cond)."""
        lam = eigvalsh(P)
        lmin, lmax = lam[0], lam[-1]
        if not lmax > 0:
            raise MPCError("the Hessian is zero: no weighted output or input depends on U")
        if lmin < -1e-9 * lmax:
            raise MPCError(f"the Hessian is not positive semidefinite (lambda_min/lambda_max = {lmin / lmax:.3g})")
        eps = max(0.0, reg_rel * lmax - lmin)
        P = P + eps * np.eye(len(P))
        return np.asfortranarray(P), eps, (lmax + eps) / (lmin + eps)

    def _setup_output_constraints(self, z_cons: tuple, stack: np.ndarray) -> None:
        p = self.pred
        try:
            Cc, z_min, z_max = z_cons
        except (TypeError, ValueError):
            raise MPCError("z_cons must be (Cc, z_min, z_max)") from None
        Cc = np.asarray(Cc, dtype=np.float64)
        nc = Cc.shape[0] if Cc.ndim == 2 else "nc"
        Cc = as_array("z_cons Cc", Cc, (nc, p.nz))
        z_min, z_max = _bound("z_min", z_min, nc), _bound("z_max", z_max, nc)
        if (z_min > z_max).any():
            raise MPCError("z_min > z_max for some output constraint")
        Gc = np.kron(np.eye(p.Hp), Cc)                          # (Hp*nc, Hp*nz)
        G = Gc @ p.Pu * self._S[None, :]
        rho = np.linalg.norm(G, axis=1)
        rho = np.where(rho > 0, rho, 1.0)
        self.Cc, self.z_min, self.z_max = Cc, z_min, z_max
        self.G = np.asfortranarray(G / rho[:, None])
        self._hx = (Gc @ p.Px) / rho[:, None]
        self._hd = Gc / rho[:, None]
        self._hd1 = self._hd @ stack
        self._zmin_s, self._zmax_s = np.tile(z_min, p.Hp) / rho, np.tile(z_max, p.Hp) / rho

    # ----------------------------------------------------------------------------------- per step
    def _seq(self, name: str, v: Any) -> np.ndarray:
        """(nz,) held over the horizon, or (Hp*nz,) / (Hp, nz) per step; finite."""
        nz, Hp = self.pred.nz, self.pred.Hp
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise MPCError(f"{name}: not a numeric array ({exc})") from None
        if a.shape == (Hp, nz):
            a = a.reshape(-1)
        if a.shape not in ((nz,), (Hp * nz,)):
            raise ShapeError(name, [(nz,), (Hp * nz,), (Hp, nz)], a.shape)
        return as_array(name, a, a.shape)

    def _plain(self, x0, r, d, u_prev) -> bool:
        """True if every argument already is a float64 array of an accepted shape (the controllers'
        case): :meth:`solve` then skips the conversions and checks finiteness once, on c."""
        nx_shape, seq_shapes, nu_shape = self._arg_shapes
        for a, shapes in ((x0, (nx_shape,)), (r, seq_shapes), (d, seq_shapes), (u_prev, (nu_shape,))):
            if a is None and shapes[0] != nx_shape:
                continue
            if type(a) is not np.ndarray or a.dtype != np.float64 or a.shape not in shapes:
                return False
        return u_prev is None or self.R_delta is None or math.isfinite(u_prev @ u_prev)

    def _data(self, x0, r, d, u_prev):
        x0 = as_array("x0", x0, (self.pred.nx,))
        r = self._seq("r", r)
        d = None if d is None else self._seq("d", d)
        u_prev = None if u_prev is None else as_array("u_prev", u_prev, (self.pred.nu,))
        return x0, r, d, u_prev

    def _linear_term(self, x0, r, d, u_prev) -> np.ndarray:
        nz = self._arg_shapes[1][0]
        if d is not None and d.shape == r.shape:                 # one product for d - r
            c = self._Kx @ x0 + (self._Kw1 if r.shape == nz else self._Kw) @ (d - r)
        else:
            c = self._Kx @ x0 - (self._Kw1 if r.shape == nz else self._Kw) @ r
            if d is not None:
                c += (self._Kw1 if d.shape == nz else self._Kw) @ d
        if u_prev is not None and self.R_delta is not None:
            c += self._Ku @ u_prev
        return c

    def _h_bounds(self, x0, d) -> tuple[np.ndarray, np.ndarray]:
        shift = self._hx @ x0
        if d is not None:
            shift += (self._hd1 if d.size == self.pred.nz else self._hd) @ d
        return self._zmin_s - shift, self._zmax_s - shift

    def _predict(self, x0: np.ndarray, U: np.ndarray, d: np.ndarray | None) -> np.ndarray:
        """Z = Px x0 + Pu U + d, with d (nz,) held over the horizon or (Hp*nz,)."""
        Z = self.pred.Px @ x0 + self.pred.Pu @ U
        if d is not None:
            Z.reshape(self.pred.Hp, -1)[:] += d.reshape(-1, self.pred.nz)
        return Z

    def solve(self, x0: np.ndarray, r: np.ndarray, d: np.ndarray | None = None,
              u_prev: np.ndarray | None = None) -> QPResult:
        """Optimal moves for state x0 (nx,), reference r and output offset d ((nz,) or (Hp*nz,)).

        ``u_prev`` (nu,) is the input applied at k-1, used by the R_delta term (0 if omitted).
        Raises ShapeError / MPCError for bad data (checked before PIQP sees it), QPSolveError if the
        solver fails or returns a point outside the input bounds.
        """
        checked = not self._plain(x0, r, d, u_prev)
        if checked:
            x0, r, d, u_prev = self._data(x0, r, d, u_prev)
        c = self._linear_term(x0, r, d, u_prev)
        if not math.isfinite(c @ c):       # NaN/inf in x0, r or d propagate into c; or |c|^2 overflows
            if not checked:
                self._data(x0, r, d, u_prev)                     # names the non-finite input
            raise MPCError("linear term is not finite (data too large)")
        h_l, h_u = (None, None) if self.G is None else self._h_bounds(x0, d)
        if c.shape != self._m_shape:                             # internal guard: PIQP does not check
            raise ShapeError("c", self._m_shape, c.shape)
        if h_l is not None and h_l.shape != (self.G.shape[0],):
            raise ShapeError("h_l", (self.G.shape[0],), h_l.shape)
        s = self._solver
        t0 = time.perf_counter()
        if h_l is None:
            s.update(c=c)
        else:
            s.update(c=c, h_l=h_l, h_u=h_u)
        status = s.solve()
        dt = time.perf_counter() - t0
        self._c, self._h = c, (h_l, h_u)
        res = s.result
        if status != piqp.PIQP_SOLVED:
            raise QPSolveError(status, f"{res.info.iter} iterations")
        V = np.array(res.x, dtype=np.float64)
        if V.shape != self._m_shape or not math.isfinite(V @ V):
            raise QPSolveError(status, "solver returned a malformed x")
        U = self._clip(V)
        self.iterations += res.info.iter
        self.solves += 1
        data = (x0.copy(), r.copy(), None if d is None else d.copy(), None if u_prev is None else u_prev.copy())
        return QPResult(U, U[: self._nu].copy(), status, int(res.info.iter), dt, self, data)

    def _clip(self, V: np.ndarray) -> np.ndarray:
        """Unscale and clip into [u_min, u_max]; a violation above 1e-6 (scaled) is a solver failure."""
        viol = np.maximum(self._x_l - V, V - self._x_u).max()
        if viol > _BOUND_TOL:
            raise QPSolveError(piqp.PIQP_NUMERICS, f"solution violates the input bounds by {viol:.3g} (scaled)")
        U = self._S * V
        np.maximum(U, self._U_lo, out=U)
        return np.minimum(U, self._U_hi, out=U)              # V finite: U stays inside

    # ----------------------------------------------------------------------------------- diagnostics
    def cost(self, U: np.ndarray, x0: np.ndarray, r: np.ndarray, d: np.ndarray | None = None,
             u_prev: np.ndarray | None = None) -> float:
        """J(U) of the module docstring, unscaled and without the regularization."""
        x0, r, d, u_prev = self._data(x0, r, d, u_prev)
        U = as_array("U", U, (self.pred.n_var,))
        return self._cost(x0, U, self._predict(x0, U, d), r, u_prev)

    def _cost(self, x0, U, Z, r, u_prev) -> float:
        p = self.pred
        E = Z.reshape(p.Hp, p.nz) - r.reshape(-1, p.nz)
        Um = U.reshape(p.Hu, p.nu)
        J = np.vdot(E @ self.Q, E) + np.vdot(Um @ self.R, Um)
        if self.R_delta is not None:
            dU = np.diff(np.vstack([np.zeros(p.nu) if u_prev is None else u_prev, Um]), axis=0)
            J += np.vdot(dU @ self.R_delta, dU)
        for Px_e, Pu_e, Q_e in self.extra:
            e = Px_e @ x0 + Pu_e @ U
            J += e @ Q_e @ e
        return float(J)

    def unconstrained_solution(self, x0: np.ndarray, r: np.ndarray, d: np.ndarray | None = None,
                               u_prev: np.ndarray | None = None) -> np.ndarray:
        """U minimizing J without bounds or output constraints: U = -S P^-1 c (P includes ``reg_eps``)."""
        x0, r, d, u_prev = self._data(x0, r, d, u_prev)
        return self._S * -cho_solve(self._chol, self._linear_term(x0, r, d, u_prev))

    def kkt_residual(self) -> dict[str, float]:
        """KKT residuals (inf-norm, scaled units) of the last :meth:`solve`.

        stationarity |P x + c + G'(z_u - z_l) + (z_bu - z_bl)| (PIQP's sign convention), primal bound and
        constraint violation, complementarity max(multiplier * slack) over finite bounds.
        """
        res = self._solver.result
        x = np.asarray(res.x)
        grad = self.P @ x + self._c + np.asarray(res.z_bu) - np.asarray(res.z_bl)
        parts = [(self._x_l, x, res.z_bl, -1.0), (self._x_u, x, res.z_bu, 1.0)]
        if self.G is not None:
            Gx = self.G @ x
            grad += self.G.T @ (np.asarray(res.z_u) - np.asarray(res.z_l))
            parts += [(self._h[0], Gx, res.z_l, -1.0), (self._h[1], Gx, res.z_u, 1.0)]
        primal = comp = 0.0
        for bound, value, mult, sign in parts:
            ok = np.isfinite(bound)
            slack = sign * (bound[ok] - value[ok])                 # >= 0 when feasible
            primal = max(primal, np.max(-slack, initial=0.0))
            comp = max(comp, np.max(np.asarray(mult)[ok] * np.abs(slack), initial=0.0))
        return {"stationarity": float(np.abs(grad).max()), "primal": float(primal),
                "complementarity": float(comp)}
