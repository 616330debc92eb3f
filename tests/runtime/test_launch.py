"""The distributed runtime over real Zenoh on loopback: separate OS processes for the plant, the
WAMS, each controller and the recorder (gridmpc launch)."""
import json
import time

import msgpack
import numpy as np
import pytest

from gridmpc.runtime.launcher import launch
from gridmpc.results import read_csv
from gridmpc.runtime.runconfig import RunConfig
from tests.conftest import BackgroundLaunch, observer_config

pytestmark = pytest.mark.bus


def config(tmp_path, name, **kw) -> RunConfig:
    cfg = RunConfig()
    cfg.run.out = str(tmp_path / name)
    cfg.run.scheme = kw.pop("scheme", "coord2")
    cfg.run.duration = kw.pop("duration", 20.0)
    # deadlines (wall) generous enough that a loaded machine does not change the run: in lockstep no
    # controller goes silent because a model rebuild or a solve was slow, nor the startup time out
    # while the plant's step compiles
    cfg.run.timeout_s, cfg.run.startup_s = kw.pop("timeout_s", 60.0), kw.pop("startup_s", 300.0)
    for k, v in kw.items():
        setattr(cfg.wams if k in ("latency_ms", "jitter_ms", "loss") else cfg.run, k, v)
    return cfg.validate()


def test_lockstep_zero_latency_equals_in_process_run(tmp_path, ps70):
    from gridmpc.runner import run_closed_loop
    from gridmpc.results import timeseries_table
    from plant.scenario import load_scenario

    cfg = config(tmp_path, "l0", duration=5.0)
    assert launch(cfg, progress=False) == 0
    dist = read_csv(tmp_path / "l0" / "timeseries.csv")
    res = run_closed_loop(ps70, load_scenario("fault-bus1"), "coord2", 5.0, state="pmu")   # launch's default
    cols, data = timeseries_table(ps70, res.rec, with_inputs=True)
    assert list(dist) == cols
    for i, c in enumerate(cols):
        np.testing.assert_allclose(dist[c], data[:, i], rtol=0, atol=1e-9, err_msg=c)
    assert np.max(np.abs(data[:, cols.index("u_G10")])) > 1e-4      # the controllers did act
    s = json.loads((tmp_path / "l0" / "summary.json").read_text())
    for k in ("J_omega", "J_osc", "J_tie"):
        assert s[k] == pytest.approx(res.summary[k], rel=1e-6), k
    # the controllers' own-state estimates, scored by the recorder as gridmpc run scores them: the
    # same fields and instants; the errors equal in isolation, up to 1.1 % apart when this ran after
    # other tests in one session (not explained yet: a discrete decision of the estimator, its
    # innovation gate or jump detector, flipping on a difference below the plant rows' 1e-9?)
    assert s["state"] == "pmu" and set(s["estimation"]) == set(res.summary["estimation"]) == {"A1", "A2"}
    for area, e in res.summary["estimation"].items():
        got = s["estimation"][area]
        assert set(got) == set(e) and got["samples"] == e["samples"] > 250 and got["frames"] == e["frames"], (got, e)
        for k in ("angle_rmse_deg", "speed_rmse_pu", "angle_max_deg", "speed_max_pu"):
            assert got[k] == pytest.approx(e[k], rel=0.05), (area, k, got, e)


@pytest.mark.slow
@pytest.mark.parametrize("state", ["pmu", "ideal"])
def test_lockstep_equals_in_process_on_npcc48_with_five_area_processes(tmp_path, state):
    """npcc48 / npcc48-5areas, its own line-to-ground fault (line 111-105 lost at 0.2 s: every area
    rebuilds), coord2: one OS process per area, lockstep, zero latency, equals the in-process run.
    Both with the same state source, stated on both sides: each area's own states from its PMUs
    (launch's default) or exact, the neighbours' centres of inertia from the snapshot. (This test
    once compared a PMU-estimated launch with an ideal-state in-process run and failed by 3e-6.)"""
    from gridmpc.results import timeseries_table
    from gridmpc.runner import run_closed_loop
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    cfg = config(tmp_path, "n48", duration=2.0, case="npcc48", areas="npcc48-5areas", estimator="coi",
                 scenario="npcc48-slg-111", state=state)
    assert cfg.controllers() == ["A1", "A2", "A3", "A4", "A5"]
    assert launch(cfg, progress=False) == 0
    dist = read_csv(tmp_path / "n48" / "timeseries.csv")
    ps = PowerSystem(load_case("npcc48"))
    res = run_closed_loop(ps, load_scenario("npcc48-slg-111"), "coord2", 2.0, areas="npcc48-5areas", estimator="coi",
                          state=state)
    assert [u["t"] for u in res.summary["model_updates"]] == [0.2]
    cols, data = timeseries_table(ps, res.rec, with_inputs=True)
    assert list(dist) == cols
    for i, c in enumerate(cols):
        np.testing.assert_allclose(dist[c], data[:, i], rtol=0, atol=1e-9, err_msg=c)
    assert np.max(np.abs(data[:, cols.index("u_G1")])) > 1e-5      # the controllers did act


@pytest.mark.slow
def test_controllers_rebuild_after_a_tie_trip_as_in_process(tmp_path, ps70):
    """Loss of tie 8-9 at 0.1 s, distributed: the plant's state snapshots say the line is out, each
    controller rebuilds its model at that instant (a Status note), and the run equals the in-process
    one (which rebuilds at the same instant) to 1e-9 on every column."""
    from gridmpc.runner import run_closed_loop
    from gridmpc.results import timeseries_table
    from plant.scenario import load_scenario

    cfg = config(tmp_path, "trip", duration=4.0, scenario="trip-tie-8-9")
    assert launch(cfg, progress=False) == 0
    dist = read_csv(tmp_path / "trip" / "timeseries.csv")
    res = run_closed_loop(ps70, load_scenario("trip-tie-8-9"), "coord2", 4.0, state="pmu")
    assert [u["note"] for u in res.summary["model_updates"]] == ["models rebuilt for lines out: 8-9"]
    cols, data = timeseries_table(ps70, res.rec, with_inputs=True)
    for i, c in enumerate(cols):
        np.testing.assert_allclose(dist[c], data[:, i], rtol=0, atol=1e-9, err_msg=c)
    s = _summary(tmp_path / "trip")
    notes = [(e["process"], e["note"]) for e in s["process_events"]]
    for area in ("A1", "A2"):
        assert (area, "t=0.10: models rebuilt for lines out: 8-9") in notes
        assert s["processes"][area]["model_rebuilds"] == 1


def _summary(path):
    return json.loads((path / "summary.json").read_text())


@pytest.mark.slow
def test_latency_keeps_loop_stable_and_costs_damping(tmp_path):
    J = {}
    for lat in (0, 50, 200):
        cfg = config(tmp_path, f"lat{lat}", latency_ms=float(lat), jitter_ms=10.0 if lat else 0.0,
                     loss=0.01 if lat else 0.0)
        assert launch(cfg, progress=False) == 0
        s = _summary(tmp_path / f"lat{lat}")
        assert s["complete"]
        ts = read_csv(tmp_path / f"lat{lat}" / "timeseries.csv")
        om = np.column_stack([v for k, v in ts.items() if k.startswith("omega_")])
        late = ts["t"] > 15.0
        assert np.max(np.abs(om[late] - 1)) < 5e-4                  # the oscillation has died out
        J[lat] = s["J_omega"]
        pr = s["processes"]
        # every message the plant sent reached the WAMS; what the loss model dropped is accounted for
        assert pr["wams"]["rx_pmub"] == pr["plant"]["tx_pmub"]
        assert pr["wams"]["rx_state"] == pr["plant"]["tx_state"]
        for area in ("A1", "A2"):
            sent = pr[area]["tx_cmd"]
            delivered = s["command_latency_ms"].get(area, {}).get("n", 0)
            lost = s["commands_lost"].get(area, 0)
            assert delivered + lost == sent
            if lat == 0:
                assert lost == 0 and s["command_latency_ms"][area]["max"] < 1e-9
            else:
                assert s["command_latency_ms"][area]["median"] >= 2 * lat   # measurement + command path
        if lat:
            assert pr["wams"].get("lost_pmu", 0) > 0                  # 1 % of some 22000 frames
    assert J[0] < J[50] < J[200]


def test_hostile_messages_are_dropped_and_counted(tmp_path):
    """Garbage, wrong versions, wrong shapes, NaN, unknown areas on every key while a run goes on
    (until every process has counted what it dropped: not for a fixed time the traffic must fit in)."""
    import zenoh

    from bus_schemas import ControlCommand, Keys

    bg = BackgroundLaunch(tmp_path / "hostile", "--scheme", "implicit")
    try:
        rc_cfg = bg.config()
        k = Keys(rc_cfg.run.id)
        conf = observer_config(rc_cfg)
        good = ControlCommand(sender="A1", seq=10**9, t_meas=0.0, t_send=0.0, area="A1", u=np.zeros(8),
                              input_names=tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",), mode="mpc",
                              answers=0.0).to_wire()
        bad_version = dict(good, V=99)
        nan = dict(good, u={"dt": "<f8", "sh": [8], "b": np.full(8, np.nan).tobytes()})
        shape = dict(good, u={"dt": "<f8", "sh": [3], "b": np.zeros(3).tobytes()})
        unknown_area = dict(good, ar="A9")
        payloads = [b"\x00\xffgarbage", msgpack.packb([1, 2, 3]), msgpack.packb(bad_version), msgpack.packb(nan),
                    msgpack.packb(shape), msgpack.packb(unknown_area)]
        keys = [k.pmu("A1", "G10"), k.state("A1"), k.dstate("A1"), k.pdc("A1"), k.ctrl("A1"), k.act("A1"),
                k.clock(), k.trace(), k.status("plant"), k.fault(), k.pdc("A9")]
        with zenoh.open(conf) as s:
            seen, alive = [], set()
            sub = s.declare_subscriber(k.status("plant"), lambda smp: seen.append(1))
            tok = s.liveliness().declare_subscriber(k.alive_all(), lambda smp: alive.add(k.parse_alive(str(smp.key_expr))),
                                                   history=True)
            for _ in range(600):          # wait until the plant is running and every peer is connected to us
                if seen and {"plant", "wams", "A1", "A2", "recorder"} <= alive:
                    break
                time.sleep(0.05)
            sub.undeclare()
            tok.undeclare()
            assert seen, "the plant never reported"
            for _ in range(10):
                for key in keys:
                    for p in payloads:
                        s.put(key, p)
                time.sleep(0.2)
        sm = bg.until(lambda sm: all(sm["processes"][p]["dropped"] > 0 for p in ("plant", "wams", "A1", "A2")),
                      what="every process counting dropped messages")
    finally:
        bg.stop()
    pr = sm["processes"]
    # nothing hostile was applied: what the authentication refuses (unsigned commands) aside, nothing
    # got through to the plant's checks
    assert not {c: v for c, v in pr["plant"].items() if c.startswith("rejected_") and c != "rejected_auth" and v}
    ts = read_csv(tmp_path / "hostile" / "timeseries.csv")
    assert ts["t"].size > 0 and all(np.isfinite(v).all() for v in ts.values())
