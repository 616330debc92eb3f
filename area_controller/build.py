"""Assemble the controllers of a scheme: area models, estimators and MPCs, once per run."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plant.errors import SettingsError
from plant.system import PowerSystem

from .area_model import AreaModel, build_model
from .areas import Area, AreaSet, central_area, load_areas
from .equivalent import build_reduced_case
from .dse import AreaDSE, DSESettings
from .estimators import BoundaryEstimator, IdealEstimator
from .schemes import SCHEMES, MPCController, MPCSettings

STATES = ("pmu", "ideal")   # where a controller's own-area state comes from


@dataclass
class ControllerBundle:
    """One controller with everything it needs to talk to the plant."""

    area: Area
    model: AreaModel
    estimator: IdealEstimator | BoundaryEstimator
    mpc: MPCController
    u_index: np.ndarray      # positions of its inputs in the plant input vector
    gen_index: np.ndarray    # plant machine indices of its units (speeds y)
    tie_rows: np.ndarray     # line rows of its ties, measured at the area end
    tie_from: np.ndarray     # measuring end is the row's from end
    dse: AreaDSE | None = None   # --state pmu: the area's own states estimated from its PMUs
    own_pos: np.ndarray = None   # positions in estimator.needed the DSE estimates (pmu), else empty
    ext_pos: np.ndarray = None   # positions the state snapshot carries (all with the ideal state)

    @property
    def name(self) -> str:
        return self.area.name

    @property
    def state(self) -> str:
        return "ideal" if self.dse is None else "pmu"

    @property
    def snapshot_cols(self) -> np.ndarray:
        """Plant state columns its state snapshot must carry (every one the estimator reads with the
        ideal state; with PMU-estimated own states only what no own PMU sees: nothing with the
        boundary estimator, the neighbours' true centres of inertia with 'coi')."""
        return np.asarray(self.estimator.cols, int)[self.ext_pos]


def build_controllers(ps: PowerSystem, scheme: str, areas: AreaSet | str | None = None,
                      settings: MPCSettings | None = None, equivalent: str = "aggregate",
                      estimator: str = "boundary", only: str | None = None, state: str = "ideal",
                      pmu_noise: float = 0.0) -> list[ControllerBundle]:
    """Controllers of ``scheme`` for the plant ``ps`` (areas: an AreaSet or a configuration name).

    estimator: "boundary" (own states exact, the equivalents from the area's boundary PMUs: local
    information only) or "coi" (the equivalents' states are the neighbours' true centre of inertia:
    an idealization that hands each area non-local information). only: build just this area's.
    state: "pmu" (the area's own states from a dynamic state estimator on its own PMUs, assuming RMS
    TVE ``pmu_noise``: ``area_controller.dse``) or "ideal" (the plant's exact states: a benchmark, not
    deployable).
    """
    if state not in STATES:
        raise SettingsError(f"state must be one of {', '.join(STATES)}, got {state!r}")
    if not (isinstance(pmu_noise, (int, float)) and np.isfinite(pmu_noise) and 0.0 <= pmu_noise <= 0.5):
        raise SettingsError(f"pmu_noise must be an RMS TVE in [0, 0.5], got {pmu_noise!r}")
    dse = DSESettings(noise_tve=float(pmu_noise)) if state == "pmu" else None
    if estimator not in ("boundary", "coi"):
        raise SettingsError(f"estimator must be 'boundary' or 'coi', got {estimator!r}")
    if scheme not in SCHEMES:
        raise SettingsError(f"unknown scheme {scheme!r}; schemes are {', '.join(SCHEMES)}")
    settings = (settings or MPCSettings()).validate()
    if scheme == "none":
        return []
    delta = settings.euler_delta if settings.discretization == "euler" else None
    if scheme == "central":
        area = central_area(ps)
        model = _cached(ps, ("central", settings.dt, settings.discretization, delta),
                        lambda: (None, build_model(ps, area, ps, dt=settings.dt, method=settings.discretization,
                                                   delta=delta)))[1]
        return [_bundle(ps, area, model, settings, feedback=None, use_ties=False, dse=dse)]
    if areas is None:
        raise SettingsError("distributed schemes need an area configuration")
    key_areas = areas if isinstance(areas, str) else ("object", id(areas))
    if isinstance(areas, str):
        areas = load_areas(areas, ps)
    feedback = None if scheme == "implicit" else settings.feedback
    out = []
    for area in areas.areas:
        if only is not None and area.name != only:
            continue

        def make(area=area):
            ac = build_reduced_case(ps, areas, area.name, inertia_mode=equivalent)
            return ac, build_model(ac.ps, area, ps, ac, dt=settings.dt, method=settings.discretization, delta=delta)

        ac, model = _cached(ps, (key_areas, area.name, equivalent, settings.dt, settings.discretization, delta), make,
                            keep=areas)
        est = BoundaryEstimator(model, ac, ps.state_names, ps.x0, ps.omega_b) if estimator == "boundary" else None
        out.append(_bundle(ps, area, model, settings, feedback=feedback, use_ties=(scheme == "coord2"), est=est,
                           dse=dse))
    return out


def _cached(ps: PowerSystem, key: tuple, make, keep=None):
    """(area case, model) for ``key``, built once per plant: the schemes of a comparison share their
    area models (linearization and discretization), only the MPCs and estimators are new. An area
    configuration given as an object is keyed by identity (and kept alive by the cache)."""
    cache = ps.__dict__.setdefault("_area_model_cache", {})
    if key not in cache:
        cache[key] = (keep, make())
    return cache[key][1]


def area_tcscs(ps, area: Area) -> list[tuple[int, int, int]]:
    """(id, from bus, to bus) of the TCSCs with both buses in the area."""
    mine = set(area.buses)
    return [(int(r[0]), int(r[1]), int(r[2])) for r in ps.case.tables["tcsc"] if int(r[1]) in mine and int(r[2]) in mine]


def _bundle(ps, area, model, settings, feedback, use_ties, est=None, dse: DSESettings | None = None) -> ControllerBundle:
    net = ps.network
    rows, at_from = [], []
    for t in area.ties:
        rows.append(t.row)
        at_from.append(net.lf[t.row] == ps.bus_idx[t.bus])
    est = est if est is not None else IdealEstimator(model, ps.state_names, ps.x0)
    n = len(est.needed)
    f = None
    if dse is not None:
        try:
            f = AreaDSE(ps, area.generators, model.input_names, area_tcscs(ps, area), dse)
        except ValueError as exc:
            raise SettingsError(f"area {area.name}: {exc}") from None
        own = np.array([i for i, nm in enumerate(est.needed) if f.has(nm)], int)
    else:
        own = np.zeros(0, int)
    ext = np.setdiff1d(np.arange(n), own)
    return ControllerBundle(
        area=area, model=model, estimator=est, dse=f, own_pos=own, ext_pos=ext,
        mpc=MPCController(name=area.name, model=model, settings=settings, feedback=feedback, use_ties=use_ties),
        u_index=np.array([ps.input_index[n] for n in model.input_names], int),
        gen_index=np.array([ps.gen_idx[g] for g in area.generators], int),
        tie_rows=np.array(rows, int), tie_from=np.array(at_from, bool))
