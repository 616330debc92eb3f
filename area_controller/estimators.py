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
