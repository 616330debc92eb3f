"""Degradation rules of an area controller (gridmpc.control): unusable readings and snapshots are
treated as missing, prediction bridges a bounded number of periods, then the caller sends zero."""
import numpy as np
import pytest

from gridmpc.control import MAX_PREDICT, ControllerRuntime, MissingMeasurement
from wams.pmu import FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED, PMUReading


@pytest.fixture(scope="module")
def built(ps70):
    """The controllers of coord2, built once and only read (reading and snapshot checks): a test that
    steps a controller gets its own (``fresh``), since a step changes the MPC's and the estimator's state."""
    from area_controller.build import build_controllers
    from area_controller.schemes import MPCSettings
    from gridmpc.driver import ControllerPort

    settings = MPCSettings().validate()
    bundles = build_controllers(ps70, "coord2", "paper70-2areas", settings)
    return settings, bundles, [ControllerPort.from_bundle(ps70, x, settings.u_max) for x in bundles]


def _driver(ps70, specs):
    from gridmpc.driver import PlantDriver
    from plant.scenario import load_scenario

    driver = PlantDriver(ps70, load_scenario("fault-bus1"), specs)
    driver.advance(0.3)                      # in the post-fault swing: the snapshots move
    return driver


@pytest.fixture
def setup(ps70, built):
    """A1's shared controller (not to be stepped) and a plant of its own at t = 0.3 s."""
    _, bundles, specs = built
    return [x for x in bundles if x.name == "A1"][0], _driver(ps70, specs)


@pytest.fixture
def fresh(ps70, built):
    """A1's controller built for this test alone, and a plant of its own at t = 0.3 s."""
    from area_controller.build import build_controllers

    settings, _, specs = built
    return build_controllers(ps70, "coord2", "paper70-2areas", settings, only="A1")[0], _driver(ps70, specs)


def reading(t=0.3, **kw):
    d = dict(pmu_id="B1", area="A1", bus=1, t=t, vm=1.0, va=0.1, freq=60.0, rocof=0.0, line_ids=("1-27",),
             p=np.array([2.0]), q=np.array([0.1]))
    d.update(kw)
    return PMUReading(**d)


@pytest.mark.parametrize("kw, why", [
    ({}, None),
    ({"flags": FLAG_INVALID}, "flagged"), ({"flags": FLAG_STALE}, "flagged"), ({"flags": FLAG_TIME_UNLOCKED}, "flagged"),
    ({"t": 0.28}, "stale"), ({"t": 0.32}, "future"),
    ({"vm": float("nan")}, "nonfinite"), ({"p": np.array([np.inf])}, "nonfinite"),
    ({"vm": 2.5}, "range"), ({"p": np.array([1e4])}, "range"), ({"q": np.array([-60.0])}, "range"),
    ({"vm": 0.0}, None),                     # a bolted fault at the bus is real data
])
def test_reading_rules(setup, kw, why):
    rt = ControllerRuntime(setup[0])
    assert rt.reading_problem(reading(**kw), 0.3) == why


def test_unusable_tie_reading_becomes_nan_and_is_counted(setup):
    rt = ControllerRuntime(setup[0])
    frames = {"B1": reading(p=np.array([1e4])), "B9": reading(pmu_id="B9", bus=9, line_ids=("9-8",)),
              "B70": reading(pmu_id="B70", bus=70, line_ids=("70-2",), flags=FLAG_STALE)}
    Va, Sa = rt.tie_phasors(frames, 0.3)
    ties = [pid for pid, _ in rt.ties]
    ok = np.isfinite(Sa)
    assert [ties[i] for i in np.flatnonzero(ok)] == ["B9"]
    assert rt.rejected == {"reading_range": 1, "reading_flagged": 1}


def test_state_rules(fresh):
    b, driver = fresh
    rt = ControllerRuntime(b)
    x, y = driver.area_state("A1")
    assert rt.state_problem(x, y) is None
    assert rt.state_problem(np.where(np.arange(x.size) == 3, np.nan, x), y) == "nonfinite"
    assert rt.state_problem(x, y + 0.2) == "range"
    assert rt.state_problem(x[:-1], y) == "layout"
    rt.step(0.3, x, y, None, None)
    assert rt.state_problem(x.copy(), y) == "frozen"          # the same snapshot again


def test_prediction_is_bounded_then_missing_then_recovers(fresh):
    b, driver = fresh
    rt = ControllerRuntime(b)
    d = driver
    frames = d.readings_at(0.3)
    x, y = d.area_state("A1")
    assert rt.step(0.3, x, y, frames, frames).mode == "mpc"
    modes = []
    for k in range(MAX_PREDICT):
        modes.append(rt.step(0.4 + 0.1 * k, None, None, None, None).mode)
    assert modes == ["predicting"] * MAX_PREDICT
    with pytest.raises(MissingMeasurement):
        rt.step(0.9, x, y, frames, frames)                      # frozen: the 0.3 s snapshot again
    assert rt.rejected["state_frozen"] == 1
    d.advance(1.0)
    x2, y2 = d.area_state("A1")
    f2 = d.readings_at(1.0)
    assert rt.step(1.0, x2, y2, f2, d.readings_at(0.98)).mode == "mpc" and rt.n_pred == 0


def test_out_of_range_speed_is_treated_as_missing(fresh):
    b, driver = fresh
    rt = ControllerRuntime(b)
    x, y = driver.area_state("A1")
    frames = driver.readings_at(driver.sim.t)
    rt.step(driver.sim.t, x, y, frames, frames)
    info = rt.step(driver.sim.t + 0.1, x + 1e-3, y + 1.0, None, None)
    assert info.mode == "predicting" and rt.rejected["state_range"] == 1


def test_a_snapshot_naming_unknown_generators_does_not_stop_the_controller(ps70):
    """gens_out is obeyed for machines of the case (the controller stops, PSSs only) and refused,
    counted, for machines it does not have (hostile or corrupt data must not disarm the control)."""
    import logging
    from collections import Counter
    from types import SimpleNamespace

    from gridmpc.runtime.area_proc import ControllerProcess

    me = SimpleNamespace(stopped=None, counters=Counter(), log=logging.getLogger("test"),
                         ctx=SimpleNamespace(ps=ps70), cfg=SimpleNamespace(run=SimpleNamespace(after_gen_trip="stop")))
    ControllerProcess.follow_gen_trips(me, None, SimpleNamespace(gens_out=("G99",)), 1.0)
    assert me.stopped is None and me.counters["bad_gens_out"] == 1
    ControllerProcess.follow_gen_trips(me, None, SimpleNamespace(gens_out=("G12",)), 1.1)
    assert me.stopped.startswith("G12 tripped") and me.counters["stopped_gen_trip"] == 1
    keep = SimpleNamespace(**{**vars(me), "stopped": None, "cfg": SimpleNamespace(run=SimpleNamespace(after_gen_trip="keep"))})
    ControllerProcess.follow_gen_trips(keep, None, SimpleNamespace(gens_out=("G12",)), 1.1)
    assert keep.stopped is None
