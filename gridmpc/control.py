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


class MissingMeasurement(Exception):
    """A reading the controller needs is not there (lost, late, invalid)."""


class ControllerRuntime:
    def __init__(self, bundle: ControllerBundle, tau: float = PMU_INTERVAL):
        self.b = bundle
        self.tau = tau
        self.ties = [(f"B{t.bus}", f"{t.bus}-{t.far}") for t in bundle.area.ties]
        self.boundary = isinstance(bundle.estimator, BoundaryEstimator)
        self.needs_frames = self.boundary or bundle.mpc.use_ties

    @property
    def name(self) -> str:
        return self.b.name

    def tie_phasors(self, frames: dict):
        """Voltage at the area end of each tie and the power entering it, from the bus PMUs."""
        Va = np.empty(len(self.ties), complex)
        Sa = np.empty(len(self.ties), complex)
        for k, (pid, lid) in enumerate(self.ties):
            f = frames.get(pid)
            if f is None or getattr(f, "flags", 0) & 1:
                raise MissingMeasurement(f"no valid reading of {pid}")
            try:
                i = list(f.line_ids).index(lid)
            except ValueError:
                raise MissingMeasurement(f"{pid} does not report line {lid}") from None
            Va[k] = f.vm * np.exp(1j * f.va)
            Sa[k] = f.p[i] + 1j * f.q[i]
        if not (np.all(np.isfinite(Va)) and np.all(np.isfinite(Sa))):
            raise MissingMeasurement("non-finite tie reading")
        return Va, Sa

    def step(self, t: float, x_data: np.ndarray, y: np.ndarray, frames_now: dict | None,
             frames_prev: dict | None) -> StepInfo:
        b = self.b
        p = None
        if b.mpc.use_ties:
            _, S = self.tie_phasors(frames_now or {})
            p = S.real - b.model.p0
        if self.boundary:
            Va, Sa = self.tie_phasors(frames_now or {})
            Vp, Sp = self.tie_phasors(frames_prev or {})
            xhat = b.estimator.estimate(t, x_data, Va, Sa, Vp, Sp, self.tau, b.mpc.predicted_state())
        else:
            xhat = b.estimator.estimate(t, x_data)
        return b.mpc.step(xhat, y, p, t)
