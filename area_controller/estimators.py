"""State estimators behind one interface, so the MPC never knows where its state comes from.

An estimator turns what a controller receives into the model's state deviation x (see
``area_model``). :class:`IdealEstimator` reads the exact plant states it needs (the area's own, and
for the equivalents the neighbours' centre-of-inertia states): ``needed`` names them, so a plant
process can publish exactly that subset as the area's state snapshot. A PMU-fed estimator
implements the same ``estimate`` signature.
"""
from __future__ import annotations

from typing import Protocol

import numpy as np

from plant.errors import SettingsError

from .area_model import AreaModel


class Estimator(Protocol):
    def estimate(self, t: float, data: np.ndarray) -> np.ndarray:
        """Model state deviation at time t from the controller's input data."""


class IdealEstimator:
    """Exact state: x = T[:, cols] (x_plant[cols] - x0_plant[cols])."""

    def __init__(self, model: AreaModel, plant_state_names: list[str], x0_plant: np.ndarray):
        cols = np.flatnonzero(np.any(model.T != 0, axis=0))
        self.cols = cols
        self.needed = [plant_state_names[i] for i in cols]
        self.T = model.T[:, cols]
        self.x0 = x0_plant[cols]

    def estimate(self, t: float, data: np.ndarray) -> np.ndarray:
        """``data``: the values of the ``needed`` plant states (absolute, not deviations)."""
        return self.T @ (data - self.x0)

    def select(self, x_plant: np.ndarray) -> np.ndarray:
        """The subset of a full plant state vector this estimator needs."""
        return x_plant[self.cols]


class BoundaryEstimator:
    """Own states exact, the equivalents' states from the area's own boundary PMUs only.

    At each tie's area end a PMU gives the voltage V_a and the power S_a into the tie. The tie's
    two-port gives the far-end voltage V_b and the current the tie delivers into the external system;
    the equivalent (``ReducedCase.Ybb``, ``J0``) says that  Ybb V_b - I_ext = sum_j J0_j exp(j d_j),  which a
    few Gauss-Newton steps solve for the neighbours' angle deviations d_j (least squares over the
    boundary buses). Their speed deviations come from an observer: the model's one-step prediction
    corrected by the fitted angle's innovation (``speed_gain``); before the first prediction, from two
    estimates ``tau`` apart (a PMU's reporting interval). The equivalents' governor states, which no
    boundary quantity reveals, are taken from the model's own one-step prediction (``x_pred``).
    """

    #: gain of the speed observer: speed = predicted speed + gain * (fitted - predicted angle) /
    #: (omega_b * elapsed time); None = the two-frame difference (phi(t) - phi(t - tau)) / (omega_b tau)
    #: (what each costs under PMU noise: README, Known limits)
    speed_gain = 0.6

    #: [pu current] a boundary bus whose fit residual exceeds this is taken as bad data: model
    #: mismatch in a swing gives up to ~1, 0.5 % PMU noise up to ~4, a 0.05 pu bias ~10
    bad_data_residual = 6.0

    #: smallest / largest singular value of the fit's Jacobian at the operating point below which the
    #: neighbours' equivalent angles count as unobservable from the boundary PMUs (the values of the
    #: shipped configurations, and what their controllers do below it: README, Commands, --areas)
    min_observability = 0.05

    def __init__(self, model: AreaModel, area_case, plant_state_names: list[str], x0_plant: np.ndarray,
                 omega_b: float):
        self.model = model
        self.ac = area_case
        self.omega_b = omega_b
        self.observability = self.observability_of(area_case)
        if self.observability < self.min_observability:
            raise SettingsError(
                f"area {model.name}: its {len(area_case.boundary)} boundary buses do not observe the "
                f"angles of its {len(area_case.groups)} neighbour equivalents (smallest / largest singular "
                f"value of the boundary fit {self.observability:.3g} < {self.min_observability:g}; the "
                f"estimates would be noise and the MPCs destabilize the grid): use the 'coi' estimator, "
                f"or an area configuration with one equivalent per neighbour area")
        eq_heads = {f"G{g.gen}" for g in area_case.groups} | {f"GOV_G{g.gen}" for g in area_case.groups}
        own_rows = [i for i, nm in enumerate(model.full_names) if nm.split(".")[0] not in eq_heads]
        Town = np.zeros_like(model.Tfull)
        Town[own_rows] = model.Tfull[own_rows]
        cols = np.flatnonzero(np.any(Town != 0, axis=0))
        self.cols = cols
        self.needed = [plant_state_names[i] for i in cols]
        self.Town = Town[:, cols]
        self.x0 = x0_plant[cols]
        names = model.full_names
        self.i_delta = [names.index(f"G{g.gen}.delta") for g in area_case.groups]
        self.i_omega = [names.index(f"G{g.gen}.omega") for g in area_case.groups]
        gov_heads = {f"GOV_G{g.gen}" for g in area_case.groups}
        self.i_gov = [i for i, nm in enumerate(names) if nm.split(".")[0] in gov_heads]
        self.i_gov_rel = [model.state_names.index(names[i]) for i in self.i_gov]
        # embedding of the model's relative state into full angles (reference angle 0), and the own
        # machines' angle rows, which fix the additive constant when an estimate comes from x_pred
        rel = {nm: j for j, nm in enumerate(model.state_names)}
        self.E = np.zeros((len(names), len(rel)))
        for i, nm in enumerate(names):
            if nm in rel:
                self.E[i, rel[nm]] = 1.0
        self.i_own_delta = [i for i in own_rows if names[i].endswith(".delta")]
        self.tie_bus = [t[0] for t in area_case.ties]
        self._phi = np.zeros(len(area_case.groups))
        self._w = np.zeros(len(area_case.groups))
        self._t_last = None
        self._Vb_last = None
        self.degraded = 0
        self.bad_data = 0           # boundary readings dropped as inconsistent

    @staticmethod
    def observability_of(area_case) -> float:
        """smallest / largest singular value of d(boundary currents)/d(equivalent angles) at the
        operating point (1 for a single equivalent; 0 for angles the boundary cannot tell apart)."""
        G = 1j * np.asarray(area_case.J0)
        sv = np.linalg.svd(np.vstack([G.real, G.imag]), compute_uv=False)
        return float(sv[-1] / sv[0]) if sv.size and sv[0] > 0 else 0.0

    def angles(self, Va: np.ndarray, Sa: np.ndarray, phi0: np.ndarray | None = None) -> np.ndarray | None:
        """Neighbour angle deviations d_j [rad] from tie-end voltages Va and powers Sa (per tie).

        Missing readings are NaN: a boundary bus enters the fit only if all its ties were read;
        None if no bus is left. ``self.complete`` says whether every boundary bus was read (else
        the unread ones were filled with their last complete values)."""
        self.complete = False
        ac = self.ac
        nb = len(ac.boundary)
        ok = np.isfinite(Va) & np.isfinite(Sa) & (np.abs(Va) > 0)
        Vb = np.zeros(nb, complex)
        cnt = np.zeros(nb)
        usable = np.ones(nb, bool)
        Iext = np.zeros(nb, complex)
        Ia = np.where(ok, np.conj(Sa / np.where(ok, Va, 1.0)), 0.0)
        for k, (_bus, b, yaa, yab, yba, ybb) in enumerate(ac.ties):
            if not ok[k]:
                usable[b] = False
                continue
            Vb[b] += (Ia[k] - yaa * Va[k]) / yab
            cnt[b] += 1
        usable &= cnt > 0
        if not usable.any():
            return None
        Vb /= np.maximum(cnt, 1)
        for k, (_bus, b, yaa, yab, yba, ybb) in enumerate(ac.ties):
            if ok[k]:
                Iext[b] -= yba * Va[k] + ybb * Vb[b]
        Vread = Vb
        for attempt in range(2):
            # the external network couples the boundary buses: Ybb V_b needs every bus's voltage, so
            # an unread bus is filled with its value from the last complete reading (good over a few ms)
            complete = bool(usable.all())
            if not complete and self._Vb_last is None:
                return None
            Vb = Vread if complete else np.where(usable, Vread, self._Vb_last)
            R = (ac.Ybb @ Vb - Iext)[usable]
            J = ac.J0[usable]
            phi = (self._phi if phi0 is None else phi0).copy()
            for _ in range(8):
                e = np.exp(1j * phi)
                r = J @ e - R
                G = 1j * J * e[None, :]
                A = np.vstack([G.real, G.imag])
                step = np.linalg.lstsq(A, -np.r_[r.real, r.imag], rcond=None)[0]
                phi += step
                if np.max(np.abs(step)) < 1e-10:
                    break
            self.residual = np.abs(J @ np.exp(1j * phi) - R)     # per usable boundary bus [pu current]
            # bad data: a residual far above what model mismatch and PMU noise give marks the worst
            # bus's reading as wrong; it is dropped (once) and the fit repeated without it
            if attempt == 0 and usable.sum() >= 2 and self.residual.max() > self.bad_data_residual:
                worst = np.flatnonzero(usable)[int(np.argmax(self.residual))]
                usable = usable.copy()
                usable[worst] = False
                self.bad_data += 1
                continue
            break
        if complete:
            self._Vb_last = Vread.copy()
        self.complete = complete
        return phi

    def estimate(self, t: float, own: np.ndarray, Va: np.ndarray, Sa: np.ndarray, Va_prev: np.ndarray,
                 Sa_prev: np.ndarray, tau: float, x_pred: np.ndarray | None = None) -> np.ndarray:
        """Model state: own = the ``needed`` plant states; Va, Sa at t and t - tau (per tie, NaN where
        missing); x_pred: the model's prediction of this state from the previous step (relative
        angles). Unless both instants read every boundary bus, the equivalents' speeds (and, if
        this instant is incomplete, their angles) are the model's prediction; without a prediction
        the angles are extrapolated from the last estimate and the speeds held (counted in
        ``self.degraded``)."""
        x = self.Town @ (own - self.x0)
        phi_prev = self.angles(Va_prev, Sa_prev)
        c_prev = self.complete
        phi = self.angles(Va, Sa, phi_prev)
        c_now = self.complete
        if not (c_now and c_prev) and x_pred is not None:
            # a speed from two fits over different sets of buses (or a stale fill) is an angle
            # error divided by tau: take the model's prediction instead, and its angle too unless
            # this instant's fit is complete
            self.degraded += 1
            xf = self.E @ x_pred
            w = xf[self.i_omega]
            if phi is None or not c_now:
                c = np.mean(x[self.i_own_delta] - xf[self.i_own_delta])
                phi = xf[self.i_delta] + c
        elif phi is None:
            self.degraded += 1
            dt_last = t - self._t_last if self._t_last is not None else 0.0
            phi = self._phi + self._w * self.omega_b * dt_last
            w = self._w
        elif phi_prev is None:
            self.degraded += 1
            w = self._w
        elif x_pred is not None and self._t_last is not None and self.speed_gain is not None:
            # observer: the model's predicted speed, corrected by the angle innovation over the
            # control period (a two-frame difference over tau would divide PMU noise by omega_b tau)
            xf = self.E @ x_pred
            c = np.mean(x[self.i_own_delta] - xf[self.i_own_delta])
            dt = max(t - self._t_last, tau)
            w = xf[self.i_omega] + self.speed_gain * (phi - xf[self.i_delta] - c) / (dt * self.omega_b)
        else:
            w = (phi - phi_prev) / (tau * self.omega_b)
        self._phi, self._w, self._t_last = phi, w, t
        x[self.i_delta] = phi
        x[self.i_omega] = w
        if x_pred is not None and self.i_gov:
            x[self.i_gov] = x_pred[self.i_gov_rel]
        return self.model.P @ x

    def select(self, x_plant: np.ndarray) -> np.ndarray:
        return x_plant[self.cols]
