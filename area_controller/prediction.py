"""Condensed (stacked) output prediction over the horizon, with move blocking.

Model: x(k+1) = Ad x(k) + Bd u(k),  z(k) = Cz x(k) + Dz u(k).
Stacks:  Z = [z(k+1); ...; z(k+Hp)]  (Hp*nz),   U = [u(k); ...; u(k+Hu-1)]  (Hu*nu).
Move blocking: u(k+j) = u(k+Hu-1) for j >= Hu (also for the Dz u(k+Hp) term).

    Z = Px x0 + Pu U,   Px = [Cz Ad; ...; Cz Ad^Hp],
    Pu = Gamma T,  Gamma[i, j] = Cz Ad^(i-j) Bd (j < i) ; Dz (j = i) ; 0,   i = 1..Hp, j = 0..Hp,
    T (blocking) maps U to [u(k); ...; u(k+Hp)]: block (j, min(j, Hu-1)) = I.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import MPCError, ShapeError, as_array

__all__ = ["Prediction", "condense", "blocking_matrix"]


@dataclass(frozen=True, eq=False)
class Prediction:
    """Stacked prediction Z = Px x0 + Pu U of a discrete model (see module docstring).

    ``T`` (Hp*nu, Hu*nu) expands U to the applied sequence [u(k); ...; u(k+Hp-1)].
    """

    Ad: np.ndarray  # (nx, nx)
    Bd: np.ndarray  # (nx, nu)
    Cz: np.ndarray  # (nz, nx)
    Dz: np.ndarray  # (nz, nu)
    Hp: int
    Hu: int
    Px: np.ndarray  # (Hp*nz, nx)
    Pu: np.ndarray  # (Hp*nz, Hu*nu)
    T: np.ndarray   # (Hp*nu, Hu*nu)

    @property
    def nx(self) -> int:
        return self.Ad.shape[0]

    @property
    def nu(self) -> int:
        return self.Bd.shape[1]

    @property
    def nz(self) -> int:
        return self.Cz.shape[0]

    @property
    def n_var(self) -> int:
        """Number of decision variables Hu*nu."""
        return self.Hu * self.nu

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Z = Px x0 + Pu U, shape (Hp*nz,)."""
        x0 = as_array("x0", x0, (self.nx,))
        U = as_array("U", U, (self.n_var,))
        return self.Px @ x0 + self.Pu @ U

    def expand(self, U: np.ndarray) -> np.ndarray:
        """Applied inputs [u(k); ...; u(k+Hp-1)] = T U, shape (Hp*nu,) (``.reshape(Hp, nu)`` per step)."""
        return self.T @ as_array("U", U, (self.n_var,))

    def simulate(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Z by stepping the model under the blocked inputs (reference for Px, Pu), shape (Hp*nz,)."""
        x = as_array("x0", x0, (self.nx,)).copy()
        u = as_array("U", U, (self.n_var,)).reshape(self.Hu, self.nu)
        Z = np.empty((self.Hp, self.nz))
        for i in range(self.Hp):
            x = self.Ad @ x + self.Bd @ u[min(i, self.Hu - 1)]
            Z[i] = self.Cz @ x + self.Dz @ u[min(i + 1, self.Hu - 1)]
        return Z.ravel()


def blocking_matrix(Hp: int, Hu: int, nu: int) -> np.ndarray:
    """T (Hp*nu, Hu*nu): [u(k); ...; u(k+Hp-1)] = T U, with u(k+j) = u(k+min(j, Hu-1))."""
    S = np.zeros((Hp, Hu))
    S[np.arange(Hp), np.minimum(np.arange(Hp), Hu - 1)] = 1.0
    return np.kron(S, np.eye(nu))


def _check_model(Ad, Bd, Cz, Dz, Hp, Hu):
    Ad = np.asarray(Ad, dtype=np.float64)
    if Ad.ndim != 2 or Ad.shape[0] != Ad.shape[1]:
        raise ShapeError("Ad", ("nx", "nx"), Ad.shape)
    nx = Ad.shape[0]
    Bd = np.asarray(Bd, dtype=np.float64)
    if Bd.ndim != 2 or Bd.shape[0] != nx:
        raise ShapeError("Bd", (nx, "nu"), Bd.shape)
    Cz = np.asarray(Cz, dtype=np.float64)
    if Cz.ndim != 2 or Cz.shape[1] != nx:
        raise ShapeError("Cz", ("nz", nx), Cz.shape)
    nu, nz = Bd.shape[1], Cz.shape[0]
    Dz = np.zeros((nz, nu)) if Dz is None else Dz
    arrays = [as_array(name, M, M_shape) for name, M, M_shape in
              (("Ad", Ad, (nx, nx)), ("Bd", Bd, (nx, nu)), ("Cz", Cz, (nz, nx)), ("Dz", Dz, (nz, nu)))]
    if int(Hp) != Hp or int(Hu) != Hu or not 1 <= Hu <= Hp:
        raise MPCError(f"horizons must be integers with 1 <= Hu <= Hp, got Hp={Hp}, Hu={Hu}")
    return (*arrays, int(Hp), int(Hu))


def condense(Ad: np.ndarray, Bd: np.ndarray, Cz: np.ndarray, Hp: int, Hu: int,
             Dz: np.ndarray | None = None) -> Prediction:
    """Build the stacked prediction (module docstring) for horizons Hp (prediction) and Hu (control)."""
    Ad, Bd, Cz, Dz, Hp, Hu = _check_model(Ad, Bd, Cz, Dz, Hp, Hu)
    nz, nu = Dz.shape
    CA = [Cz]                                   # CA[i] = Cz Ad^i, i = 0..Hp
    for _ in range(Hp):
        CA.append(CA[-1] @ Ad)
    Px = np.vstack(CA[1:])
    markov = np.stack(CA[:Hp]) @ Bd             # markov[m] = Cz Ad^m Bd, (Hp, nz, nu)
    gamma = np.zeros((Hp, nz, Hp + 1, nu))      # row block i-1 (z(k+i)), column block j (u(k+j))
    rows, cols = np.nonzero(np.tril(np.ones((Hp, Hp + 1), dtype=bool)))   # j <= i-1
    gamma[rows, :, cols, :] = markov[rows - cols]
    gamma[np.arange(Hp), :, np.arange(1, Hp + 1), :] = Dz
    T_full = blocking_matrix(Hp + 1, Hu, nu)
    Pu = gamma.reshape(Hp * nz, (Hp + 1) * nu) @ T_full
    return Prediction(Ad=Ad, Bd=Bd, Cz=Cz, Dz=Dz, Hp=Hp, Hu=Hu, Px=Px, Pu=Pu, T=T_full[: Hp * nu])
