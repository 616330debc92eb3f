"""Linear prediction models of one area (or the whole grid) for the MPC.

An :class:`AreaModel` linearizes the area's own case (``equivalent.build_reduced_case``) — or the full
case for the centralized MPC — at the operating point, with the area's inputs and, as outputs, the
speed deviations of its generators and the active power of its tie lines at its own end.

Angles are referenced to one machine of the model (the one with the largest H*S, usually an
equivalent): the state keeps delta_i - delta_ref and drops delta_ref. The dynamics only depend on
angle differences (A times the all-angles vector is zero), so this is exact, removes the zero
eigenvalue, and a common frequency drift of the grid no longer looks like a state deviation.

``plant_map`` turns a plant state vector into the model's state deviation: the area's own states are
read by name; an equivalent machine's angle and speed are its neighbour's centre of inertia, its
governor states the members' sum on the system base (the *ideal* estimator; a PMU-based estimator
replaces this later).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant.linearize import LinearModel, linearize
from plant.system import PowerSystem

from .areas import Area, inertia
from .discretize import discretize
from .equivalent import ReducedCase


@dataclass
class AreaModel:
    """dx/dt = A x + B u; speed deviations y = Cy x; tie powers p = Ct x (deviations)."""

    name: str
    A: np.ndarray
    B: np.ndarray
    Cy: np.ndarray
    Ct: np.ndarray
    state_names: list[str]
    input_names: list[str]
    speed_names: list[str]
    tie_names: list[str]
    ref_machine: str
    T: np.ndarray            # plant deviation -> model state:  x = T (x_plant - x0_plant)
    P: np.ndarray            # full-angle model state -> model state (relative angles)
    Tfull: np.ndarray        # plant deviation -> full-angle model state
    full_names: list[str]    # full-angle model state names
    dt: float
    Ad: np.ndarray
    Bd: np.ndarray
    p0: np.ndarray           # operating-point tie powers [pu]
    linear: LinearModel

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def nu(self) -> int:
        return self.B.shape[1]

    def state_from_plant(self, x_plant: np.ndarray, x0_plant: np.ndarray) -> np.ndarray:
        return self.T @ (x_plant - x0_plant)


def _relative_angles(lm: LinearModel, ref: str):
    """P (drop ref angle, subtract it from the others) and E (embed with ref angle 0)."""
    names = lm.state_names
    n = len(names)
    ang = [i for i, s in enumerate(names) if s.endswith(".delta")]
    r = names.index(f"{ref}.delta")
    keep = [i for i in range(n) if i != r]
    P = np.zeros((n - 1, n))
    for row, i in enumerate(keep):
        P[row, i] = 1.0
        if i in ang:
            P[row, r] = -1.0
    E = np.zeros((n, n - 1))
    for row, i in enumerate(keep):
        E[i, row] = 1.0
    return P, E, [names[i] for i in keep]


def build_model(ps_model: PowerSystem, area: Area, plant: PowerSystem, area_case: ReducedCase | None = None,
                dt: float = 0.1, method: str = "zoh", delta: float | None = None) -> AreaModel:
    """Linear model of ``area`` from ``ps_model`` (its own case, or the full case for ``central``)."""
    speeds = [f"omega_G{g}" for g in area.generators]
    ties = area.tie_outputs
    lm = linearize(ps_model, inputs=area.inputs, outputs=speeds + ties)
    M = inertia(ps_model)
    ref = f"G{int(ps_model.gen_numbers[int(np.argmax(M))])}"
    P, E, names = _relative_angles(lm, ref)
    A = P @ lm.A @ E
    B = P @ lm.B
    C = lm.C @ E
    ny = len(speeds)
    Ad, Bd = discretize(A, B, dt, method=method, delta=delta)
    Tmap = _plant_map(ps_model, lm, plant, area_case)
    return AreaModel(name=area.name, A=A, B=B, Cy=C[:ny], Ct=C[ny:], state_names=names, input_names=list(area.inputs),
                     speed_names=speeds, tie_names=ties, ref_machine=ref, T=P @ Tmap, P=P, Tfull=Tmap,
                     full_names=list(lm.state_names), dt=dt, Ad=Ad, Bd=Bd,
                     p0=lm.y0[ny:], linear=lm)


def _plant_map(ps_model: PowerSystem, lm: LinearModel, plant: PowerSystem, area_case: ReducedCase | None) -> np.ndarray:
    """Matrix mapping plant state deviations onto the model's (full-angle) state deviations."""
    Tm = np.zeros((len(lm.state_names), plant.n_states))
    groups = {f"G{g.gen}": g for g in (area_case.groups if area_case else [])}
    for i, nm in enumerate(lm.state_names):
        head, st = nm.split(".")
        if head in groups:
            g = groups[head]
            if st in ("delta", "omega"):
                for gen, w in zip(g.members, g.weights):
                    Tm[i, plant.index(f"G{gen}.{st}")] += w
            elif head.startswith("GOV_") or st in ("x1", "x2", "x3"):
                pass
            continue
        if head.startswith("GOV_G") and head[4:] in groups:
            g = groups[head[4:]]
            for gen, w in zip(g.members, g.gov_weights):
                Tm[i, plant.index(f"GOV_G{gen}.{st}")] += w
            continue
        Tm[i, plant.index(nm)] = 1.0
    return Tm
