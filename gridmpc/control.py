"""Controller side of the closed loop, shared by the in-process runner and the area-controller
process: from an area's state snapshot and its PMU readings to the inputs to apply.

Readings are anything with the attributes of a PMU frame (``vm``, ``va``, ``line_ids``, ``p``, ``q``):
``wams.pmu.PMUReading`` in process, ``bus_schemas.PMUFrame`` over the bus.
"""
from __future__ import annotations

import numpy as np

from area_controller.build import ControllerBundle
from area_controller.estimators import BoundaryEstimator
from area_controller.schemes import StepInfo

PMU_INTERVAL = 0.02   # s: reporting interval the boundary estimator differentiates over
MAX_PREDICT = 5       # control periods a controller may bridge with its own model's prediction


class MissingMeasurement(Exception):
    """A reading the controller needs is not there (lost, late, invalid)."""


class ControllerRuntime:
    def __init__(self, bundle: ControllerBundle, tau: float = PMU_INTERVAL):
        self.b = bundle
        self.tau = tau
        self.ties = [(f"B{t.bus}", f"{t.bus}-{t.far}") for t in bundle.area.ties]
        self.boundary = isinstance(bundle.estimator, BoundaryEstimator)
        self.needs_frames = self.boundary or bundle.mpc.use_ties
        self.n_pred = 0          # consecutive steps bridged by prediction

    @property
    def name(self) -> str:
        return self.b.name

    def tie_phasors(self, frames: dict):
        """Voltage at the area end of each tie and the power entering it, from the bus PMUs (NaN
        where a reading is missing, invalid, stale or non-finite)."""
        Va = np.full(len(self.ties), np.nan + 0j)
        Sa = np.full(len(self.ties), np.nan + 0j)
        for k, (pid, lid) in enumerate(self.ties):
            f = frames.get(pid)
            if f is None or getattr(f, "flags", 0) & 3:
                continue
            try:
                i = list(f.line_ids).index(lid)
            except ValueError:
                continue
            Va[k] = f.vm * np.exp(1j * f.va)
            Sa[k] = f.p[i] + 1j * f.q[i]
        return Va, Sa

    def estimate(self, t, x_data, frames_now, frames_prev):
        """(x_hat, p): model state and tie-power deviations from the data; MissingMeasurement if
        something needed is not there."""
        b = self.b
        if x_data is None:
            raise MissingMeasurement("no state snapshot")
        p = None
        Va = Sa = None
        if self.needs_frames:
            Va, Sa = self.tie_phasors(frames_now or {})
        if self.boundary:
            Vp, Sp = self.tie_phasors(frames_prev or {})
            xhat = b.estimator.estimate(t, x_data, Va, Sa, Vp, Sp, self.tau, b.mpc.predicted_state())
        else:
            xhat = b.estimator.estimate(t, x_data)
        if b.mpc.use_ties:
            p = Sa.real - b.model.p0
            miss = ~np.isfinite(p)
            if miss.any():       # an unread tie: the model's own value for it
                p[miss] = (b.model.Ct @ xhat)[miss]
        return xhat, p

    def step(self, t: float, x_data: np.ndarray | None, y: np.ndarray | None, frames_now: dict | None,
             frames_prev: dict | None) -> StepInfo:
        """The move at t. Missing data are bridged with the model's own prediction for up to
        MAX_PREDICT steps (mode "predicting"); after that MissingMeasurement propagates (the caller
        sends zero)."""
        b = self.b
        try:
            xhat, p = self.estimate(t, x_data, frames_now, frames_prev)
            self.n_pred = 0
        except MissingMeasurement:
            xp = b.mpc.predicted_state()
            if xp is None or self.n_pred >= MAX_PREDICT:
                raise
            self.n_pred += 1
            info = b.mpc.step(xp, b.model.Cy @ xp, b.model.Ct @ xp if b.mpc.use_ties else None, t)
            if info.mode == "mpc":
                info.mode = "predicting"
            return info
        return b.mpc.step(xhat, y, p, t)
