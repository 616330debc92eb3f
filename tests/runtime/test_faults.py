"""Faults injected over real Zenoh on loopback (gridmpc launch): grid, measurement, network and
process faults, each with the behaviour it must cause; refusals; a seeded chaos run.

Each group of faults shares one distributed run (a module fixture) with the faults at separate
times, and every test asserts on that run's summary.json, its Status notes and its time series."""
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from gridmpc.runtime.launcher import launch
from gridmpc.results import read_csv
from gridmpc.runtime.runconfig import RunConfig
from tests.conftest import BackgroundLaunch, observer_config

pytestmark = [pytest.mark.bus, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
A1_INPUTS = [f"u_G{g}" for g in range(10, 17)] + ["u_TCSC"]
A2_INPUTS = [f"u_G{g}" for g in range(1, 10)]
def scenario(path: Path, name: str, duration: float, inject: str, disturbance: bool = True) -> Path:
    """A scenario of the faults ``inject`` ([[inject]] tables), on top of the paper's bus-1 fault."""
    base = 'extends = "fault-bus1"\n' if disturbance else ""
    path.write_text(f'{base}name = "{name}"\nduration = {duration}\n' + inject)
    return path


def run(tmp: Path, name: str, sc: Path, duration: float, scheme: str = "coord2", **kw) -> dict:
    cfg = RunConfig()
    cfg.run.out = str(tmp / name)
    cfg.run.scheme = scheme
    cfg.run.scenario = str(sc)
    cfg.run.duration = duration
    # lockstep: the plant waits this long (wall) for a command before it calls the controller silent;
    # generous, so that a loaded machine (a model rebuild, a slow solve) does not make one silent.
    # The hang/restart group sets it short: there, going silent is what is tested.
    cfg.run.timeout_s = 30.0
    cfg.run.startup_s = 300.0      # a deadline for the processes to join (a first compile under load)
    # these rules are the state snapshot's (missing, frozen, flagged STATE): the ideal own state,
    # which is where the snapshot carries the area's states (the PMU-estimated path: test_pmu_state)
    kw.setdefault("state", "ideal")
    for k, v in kw.items():
        setattr(cfg.run, k, v)
    rc = launch(cfg.validate(), progress=False)
    out = {"rc": rc, "dir": tmp / name}
    if (tmp / name / "summary.json").exists():
        out["summary"] = json.loads((tmp / name / "summary.json").read_text())
    if (tmp / name / "timeseries.csv").exists():
        out["ts"] = read_csv(tmp / name / "timeseries.csv")
    out["launcher"] = json.loads((tmp / name / "launcher.json").read_text())
    return out


def survived(r, names=("plant", "wams", "recorder", "A1", "A2")) -> None:
    """Every process's last incarnation ended normally: exit code 0, or (a controller restarted too
    late to see the end) still running when the launcher stopped the run."""
    procs = r["launcher"]["processes"]
    for n in names:
        p = procs[n]
        late = p["stopped_by_launcher"] and p["starts"] > 1 and p["exit"] in (128 + signal.SIGTERM, -signal.SIGTERM)
        assert p["exit"] == 0 or late, (n, p)


def group_run(tmp_path_factory, ps70, name: str, inject: str, duration: float = 8.0,
              disturbance: bool = True, **kw) -> dict:
    """One distributed run of a group of faults, with the J of "none" under the same grid events
    (``kw``: [run] settings)."""
    tmp = tmp_path_factory.mktemp(name)
    sc = scenario(tmp / f"{name}.toml", name, duration, inject, disturbance=disturbance)
    r = run(tmp, "run", sc, duration, **kw)
    r["none"] = none_J(ps70, sc, duration)
    return r


def none_J(ps70, sc: Path, duration: float) -> float:
    from gridmpc.runner import run_closed_loop
    from plant.scenario import load_scenario

    return run_closed_loop(ps70, load_scenario(sc), "none", duration).summary["J_omega"]


def notes(s, process=None):
    return [(e["t"], e["note"]) for e in s["process_events"] if process is None or e["process"] == process]


def window(ts, lo, hi):
    return (ts["t"] >= lo - 1e-9) & (ts["t"] < hi - 1e-9)


def inputs(ts, names):
    return np.column_stack([ts[c] for c in names])


# ---------------------------------------------------------------------------------------- grid
@pytest.fixture(scope="module")
def grid(tmp_path_factory, ps70):
    return group_run(tmp_path_factory, ps70, "grid", """
[[inject]]
at = 0.5
kind = "bus_fault"
bus = 1
duration = 0.05
[[inject]]
at = 2.0
kind = "line_trip"
line = "1-27"
duration = 1.0
[[inject]]
at = 4.0
kind = "load_step"
bus = 20
dP = 2.0
[[inject]]
at = 6.5
kind = "gen_trip"
gen = 1
""", disturbance=False)


def test_grid_faults_are_applied_by_the_plant_at_their_times(grid):
    assert grid["rc"] == 0
    s, ts = grid["summary"], grid["ts"]
    acks = {f["id"]: f for f in s["faults"]}
    assert all(f["accepted"] and f["acks"][0]["by"] == "plant" for f in acks.values())
    assert "fault(bus=1) at t=0.5 s" in acks["f1"]["acks"][0]["reason"]
    # the bus-1 fault: voltage collapses at bus 1 for 50 ms, then recovers
    v1 = ts["V_1"]
    assert np.max(v1[window(ts, 0.505, 0.55)]) < 0.05 and np.min(v1[window(ts, 0.7, 2.0)]) > 0.8
    # the tie 1-27 carries nothing while it is open, and power again after reclosing
    p = ts["P_1_27"]
    assert np.max(np.abs(p[window(ts, 2.005, 3.0)])) < 1e-9
    assert np.max(np.abs(p[window(ts, 3.0, 3.9)])) > 0.02 and np.max(np.abs(p[window(ts, 1.0, 2.0)])) > 0.02
    # the load step pulls the mean frequency down (the governors take some of it back)
    om = np.column_stack([v for k, v in ts.items() if k.startswith("omega_G")])
    dev = om.mean(axis=1) - 1.0
    assert np.mean(dev[window(ts, 4.5, 6.0)]) < np.mean(dev[window(ts, 3.0, 4.0)]) - 1e-5
    # the tripped unit delivers nothing
    assert np.max(np.abs(ts["Pe_G1"][window(ts, 6.52, 8.0)])) < 1e-9
    assert np.max(np.abs(ts["Pe_G1"][window(ts, 6.0, 6.5)])) > 1.0
    # the controllers kept controlling through the fault, the line trip (their models rebuilt for
    # the grid without 1-27, and again after the reclosure) and the load step; the generator trip
    # stopped them (PSSs only from 6.5 s), and they did better than the PSSs alone
    pr = s["processes"]
    for a in ("A1", "A2"):
        got = [n for _, n in notes(s, a)]
        assert "t=2.00: models rebuilt for lines out: 1-27" in got and "t=3.00: models rebuilt for lines out: none" in got
        assert pr[a]["model_rebuilds"] == 2 and pr[a]["stopped_gen_trip"] == 1
        assert pr[a].get("mode_fallback", 0) == round((8.0 - 6.5) / 0.1)   # the instants 6.5 ... 7.9
        assert any("G1 tripped" in n and "fallback" in n for n in got)
    u = inputs(ts, A1_INPUTS + A2_INPUTS)
    assert np.all(u[window(ts, 6.6, 8.0)] == 0.0) and np.any(u[window(ts, 5.0, 6.5)] != 0.0)
    assert s["J_omega"] < grid["none"]


# ---------------------------------------------------------------------------------------- measurement
MEAS = """
[[inject]]
at = 1.0
kind = "pmu_dropout"
area = "A1"
pmu = "*"
duration = 0.3
[[inject]]
at = 2.0
kind = "pmu_dropout"
area = "A2"
pmu = "STATE"
duration = 1.0
[[inject]]
at = 3.5
kind = "pmu_freeze"
area = "A1"
pmu = "STATE"
duration = 0.3
[[inject]]
at = 3.5
kind = "pmu_freeze"
area = "A2"
pmu = "B8"
duration = 0.3
[[inject]]
at = 4.5
kind = "pmu_value"
area = "A2"
pmu = "B2"
value = 10000.0
duration = 0.5
[[inject]]
at = 5.5
kind = "pmu_timestamp"
area = "A1"
pmu = "B9"
value = 0.4
duration = 0.5
[[inject]]
at = 6.2
kind = "pmu_nan"
area = "A1"
pmu = "B1"
duration = 0.3
[[inject]]
at = 6.6
kind = "pmu_bias"
area = "A2"
pmu = "B27"
value = 0.05
duration = 0.4
[[inject]]
at = 7.0
kind = "pmu_noise"
area = "A1"
pmu = "*"
value = 0.01
duration = 0.5
"""


@pytest.fixture(scope="module")
def meas(tmp_path_factory, ps70):
    return group_run(tmp_path_factory, ps70, "meas", MEAS)


def test_measurement_faults_are_accepted_by_the_wams(meas):
    assert meas["rc"] == 0
    s = meas["summary"]
    assert len(s["faults"]) == 9 and all(f["accepted"] and f["acks"][0]["by"] == "wams" for f in s["faults"])
    w = s["processes"]["wams"]
    for k in ("dropout", "state_dropout", "state_freeze", "freeze", "value", "timestamp", "nan", "bias", "noise"):
        assert w.get(f"tampered_{k}", 0) > 0, k


def test_all_pmus_lost_means_no_command_and_the_plant_is_told(meas):
    s = meas["summary"]
    assert s["instants_without_data"]["A1"] == 3          # 1.0, 1.1, 1.2
    assert s["processes"]["plant"]["no_data"] == 3


def test_missing_state_predicts_a_bounded_number_of_periods_then_zero(meas):
    s, ts = meas["summary"], meas["ts"]
    a2 = notes(s, "A2")
    assert (2.0, "t=2.00: mode mpc -> predicting") in a2
    assert any(t == 2.5 and "predicting -> fallback (no state snapshot)" in n for t, n in a2)
    assert any(t == 3.0 and "fallback -> mpc" in n for t, n in a2)
    pr = s["processes"]["A2"]
    assert pr["mode_fallback"] == 5 and pr["missing_state"] == 10
    assert np.all(inputs(ts, A2_INPUTS)[window(ts, 2.5, 3.0)] == 0.0)       # zero input in fallback
    assert np.any(inputs(ts, A2_INPUTS)[window(ts, 3.0, 3.5)] != 0.0)


def test_frozen_state_and_flagged_readings_are_rejected(meas):
    pr = meas["summary"]["processes"]
    assert pr["A1"]["rejected_state_frozen"] == 3          # 3.5, 3.6, 3.7: bridged by prediction
    assert pr["A1"]["mode_predicting"] >= 3
    assert pr["A2"]["rejected_reading_flagged"] >= 3       # B8 frozen: flagged stale
    assert pr["A1"]["rejected_reading_flagged"] >= 3       # B1 NaN: flagged invalid


def test_bad_value_is_rejected_as_out_of_range(meas):
    assert meas["summary"]["processes"]["A2"]["rejected_reading_range"] >= 5


def test_wrong_timestamp_is_refused_by_the_pdc(meas):
    pr = meas["summary"]["processes"]
    assert pr["wams"]["pdc_A1_future"] == 30               # 0.5 s of 60 frames/s (the default rate), stamped 0.4 s ahead


def test_measurement_faults_leave_the_loop_better_than_pss_alone(meas):
    s, ts = meas["summary"], meas["ts"]
    assert s["J_omega"] < meas["none"]
    om = np.column_stack([v for k, v in ts.items() if k.startswith("omega_G")])
    assert np.max(np.abs(om[ts["t"] > 7.0] - 1.0)) < np.max(np.abs(om[ts["t"] < 2.0] - 1.0)) / 5   # decaying
    pr = s["processes"]
    assert pr["A1"]["mode_mpc"] > 60 and pr["A2"]["mode_mpc"] > 60
    for f in s["faults"]:
        assert np.isfinite(f["J_omega_after"])


# ---------------------------------------------------------------------------------------- network
NET = """
[[inject]]
at = 1.0
kind = "net_latency"
area = "A1"
value = 300.0
duration = 1.0
path = "all"
[[inject]]
at = 2.5
kind = "net_loss"
area = "A2"
value = 0.5
duration = 1.5
path = "meas"
[[inject]]
at = 4.5
kind = "net_partition"
area = "A1"
duration = 1.0
"""


@pytest.fixture(scope="module")
def net(tmp_path_factory, ps70):
    return group_run(tmp_path_factory, ps70, "net", NET)


def test_latency_spike_delays_commands(net):
    assert net["rc"] == 0
    s = net["summary"]
    assert s["processes"]["A1"]["rejected_stale_set"] >= 9      # 300 ms old: the controller does not act on it
    assert s["processes"]["A1"]["mode_fallback"] >= 4          # 5 periods predicted, then zero
    assert s["processes"]["plant"]["rejected_stale"] >= 9      # and the plant would not apply it anyway
    assert s["command_latency_ms"]["A2"]["max"] <= 20 + 1e-6   # A2: at most the PDC wait for a partial set


def test_loss_burst_drops_measurements(net):
    w = net["summary"]["processes"]["wams"]
    lost = sum(v for k, v in w.items() if k.startswith("link_pmu_B") and k.endswith("_dropped")
               and k.split("_")[2] in ("B2", "B8", "B27"))
    assert 0.3 * 75 * 3 < lost < 0.7 * 75 * 3                  # half of 1.5 s x 50 frames/s x 3 tie PMUs


def test_partition_holds_then_ramps_the_cut_off_area_to_zero(net):
    s, ts = net["summary"], net["ts"]
    assert s["instants_without_data"]["A1"] >= 10
    plant = notes(s, "plant")
    assert any("no command from A1" in n and "ramping" in n for _, n in plant)
    u1 = inputs(ts, A1_INPUTS)
    assert np.all(u1[window(ts, 5.4, 5.5)] == 0.0)              # hold 0.5 s + ramp 0.5 s after 4.4
    assert np.any(u1[window(ts, 5.6, 6.5)] != 0.0)              # and it came back
    assert np.any(inputs(ts, A2_INPUTS)[window(ts, 4.6, 5.5)] != 0.0)   # A2 went on controlling
    assert s["J_omega"] < net["none"]


# ---------------------------------------------------------------------------------------- process
# lockstep runs on while the new A1 starts (3-4 s of wall time, more on a busy machine), and with
# only A2 to wait for the plant covers 15-20 s of sim time meanwhile: leave it room
PROC_T = 40.0


@pytest.fixture(scope="module")
def proc(tmp_path_factory, ps70):
    return group_run(tmp_path_factory, ps70, "proc", """
[[inject]]
at = 2.0
kind = "proc_hang"
process = "A2"
duration = 1.0
[[inject]]
at = 4.0
kind = "proc_restart"
process = "A1"
""", duration=PROC_T, silent_speed=1.0, timeout_s=5.0)   # silent after 5 s; then 1 sim s per wall s


def test_hung_controller_is_detected_held_and_rejoins(proc):
    assert proc["rc"] == 0
    # the restarted one is named, nobody was lost
    assert proc["summary"]["restarted"] == ["A1"] and not proc["summary"]["degraded"]
    s = proc["summary"]
    plant = notes(s, "plant")
    t_silent = [t for t, n in plant if "A2 silent" in n]
    t_back = [t for t, n in plant if "A2 rejoined" in n]
    assert t_silent and 1.95 <= t_silent[0] <= 2.5
    # it rejoins after the resume at 3 s (how much later depends on how far the plant, not waiting for
    # a silent controller, ran on while the resumed process worked through its backlog: machine load),
    # and from then on it controls to the end
    assert t_back and t_back[0] >= 2.95
    assert s["processes"]["A2"]["mode_mpc"] >= 20 + 10    # 0-2 s before the hang, and a second or more after
    survived(proc)                                                # A2 (and the restarted A1) got to the end
    assert proc["launcher"]["processes"]["A1"]["starts"] == 2
    assert any("stopped A2" in n for _, n in notes(s, "launcher"))


def test_restarted_controller_rejoins_and_resumes_within_a_few_periods(proc):
    s, ts = proc["summary"], proc["ts"]
    assert any("restarted A1" in n for _, n in notes(s, "launcher"))
    # rejoined: its token reached the plant, or its first command on time did (whichever came first)
    back = [t for t, n in notes(s, "plant") if "A1 rejoined" in n]
    assert back, notes(s)
    t_join = back[0]
    u1 = inputs(ts, A1_INPUTS)
    later = ts["t"] > t_join
    moving = np.any(u1 != 0.0, axis=1) & later
    # while A1 was down the plant held its last command, then ramped it to zero: at zero from 1 s
    # (hold 0.5 s + ramp 0.5 s) after it went silent at the latest, if the new process took that long
    # (how much sim time a restart takes depends on the machine: it can be back within the hold)
    t_sil = [t for t, n in notes(s, "plant") if "A1 silent" in n]
    assert t_sil and 3.95 <= t_sil[0] <= t_join
    u_last = np.abs(u1[window(ts, t_sil[0] - 0.1, t_sil[0])]).max(axis=0)
    down = window(ts, t_sil[0], t_join)
    assert np.all(np.abs(u1[down]) <= u_last + 1e-12)            # held or ramped, never more
    assert np.all(u1[window(ts, t_sil[0] + 1.0 + 0.05, t_join)] == 0.0)
    # the new process moves them within 5 periods
    assert moving.any() and ts["t"][moving][0] <= t_join + 0.5
    # the new process controls from its rejoin to the end (how much sim time passed while it started
    # depends on how fast the plant runs on without it: machine load)
    assert s["processes"]["A1"]["mode_mpc"] >= int((PROC_T - t_join) / 0.1) - 5
    assert s["J_omega"] < proc["none"]


def _kill_run(tmp, name, inject, duration):
    sc = scenario(tmp / f"{name}.toml", name, duration, inject)
    return run(tmp, name, sc, duration), sc


def test_killing_one_controller_is_no_worse_than_pss_alone(tmp_path, ps70):
    r, sc = _kill_run(tmp_path, "kill1", """
[[inject]]
at = 1.0
kind = "proc_kill"
process = "A1"
""", 8.0)
    assert r["rc"] == 5                                          # degraded: a controller was lost
    s, ts = r["summary"], r["ts"]
    assert s["degraded"] and s["controllers_lost"] == ["A1"] and s["died"] == ["A1"]
    assert s["J_omega"] <= none_J(ps70, sc, 8.0)
    # the launcher kills at the first clock tick it sees at or after 1 s: on a loaded machine the
    # plant (waiting for A1, which is alive) may be a little further on; held 0.5 s, ramped 0.5 s
    # from A1's last command, which is at most the instant the plant saw it go silent
    t_sil = [t for t, n in notes(s, "plant") if "A1 silent" in n]
    assert t_sil and 1.0 - 1e-9 <= t_sil[0] < 6.0
    assert np.all(inputs(ts, A1_INPUTS)[ts["t"] > t_sil[0] + 1.05] == 0.0)
    a2 = s["processes"]["A2"]
    assert a2["mode_mpc"] >= 79                                  # the other area went on to the end
    survived(r, ("plant", "wams", "recorder", "A2"))
    assert r["launcher"]["processes"]["A1"]["exit"] == -signal.SIGKILL
    assert np.any(inputs(ts, A2_INPUTS)[ts["t"] > t_sil[0] + 1.05] != 0.0)


def test_killing_both_controllers_gives_the_pss_only_run(tmp_path, ps70):
    from gridmpc.results import timeseries_table
    from gridmpc.runner import run_closed_loop
    from plant.scenario import load_scenario

    r, sc = _kill_run(tmp_path, "kill2", """
[[inject]]
at = 0.0
kind = "proc_kill"
process = "A1"
[[inject]]
at = 0.0
kind = "proc_kill"
process = "A2"
""", 6.0)
    assert r["rc"] == 5 and sorted(r["summary"]["controllers_lost"]) == ["A1", "A2"]
    ts = r["ts"]
    u = inputs(ts, A1_INPUTS + A2_INPUTS)
    assert np.all(u[ts["t"] > 1.05] == 0.0)
    ref = run_closed_loop(ps70, load_scenario(sc), "none", 6.0)
    cols, data = timeseries_table(ps70, ref.rec)
    for c in cols:
        if c.startswith("omega_") or c == "P_1_2":
            # what the controllers held from the steady state before the fault is (almost) nothing
            np.testing.assert_allclose(ts[c], data[:, cols.index(c)], rtol=0, atol=1e-6, err_msg=c)


# ---------------------------------------------------------------------------------------- refusals
def _cli(*args, timeout=180):
    return subprocess.run([sys.executable, "-m", "gridmpc.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_invalid_fault_commands_are_refused_on_the_console_and_on_the_bus(tmp_path):
    # the run goes on until the recorder has every answer (not for a fixed time the seven calls must fit in)
    bg = BackgroundLaunch(tmp_path / "run", "--scenario", scenario(tmp_path / "bg.toml", "bg", 20.0, ""))
    ids = ("bad1", "bad2", "bad3", "bad4", "bad5", "ok1")
    try:
        bg.config()
        conf = str(tmp_path / "run" / "run.toml")
        p = _cli("inject", "--timeout", "60", "--config", conf, "frobnicate")                 # refused locally
        assert p.returncode == 2 and "unknown fault kind 'frobnicate'" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--no-check", "--id", "bad1", "frobnicate", "x=1")
        assert p.returncode == 1 and "refused by plant" in p.stderr and "unknown fault kind" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--id", "bad2", "bus_fault", "bus=999", "duration=0.05")
        assert p.returncode == 1 and "no bus 999 in the case" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--no-check", "--id", "bad3", "pmu_dropout", "area=A1", "pmu=B1",
                 "duration=-1")
        assert p.returncode == 1 and "refused by wams" in p.stderr and "duration must be > 0" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--id", "bad4", "pmu_dropout", "area=A1", "pmu=B2", "duration=1")
        assert p.returncode == 1 and "no PMU 'B2' in area A1" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--id", "bad5", "proc_kill", "process=plant")
        assert p.returncode == 1 and "refused by launcher" in p.stderr
        p = _cli("inject", "--timeout", "60", "--config", conf, "--id", "ok1", "load_step", "bus=20", "dP=0.5")
        assert p.returncode == 0 and "accepted by plant" in p.stdout
        s = bg.until(lambda s: set(ids) <= {f["id"] for f in s["faults"] if f["acks"]}
                     and s["processes"]["plant"]["faults_refused"] == 2 and s["processes"]["wams"]["faults_refused"] == 2,
                     what="every answer in the recorder's summary")
    finally:
        bg.stop()
    by_id = {f["id"]: f for f in s["faults"]}
    for fid in ("bad1", "bad2", "bad3", "bad4", "bad5"):
        assert not by_id[fid]["accepted"] and by_id[fid]["acks"][0]["reason"], fid
    assert by_id["ok1"]["accepted"]


def test_a_refused_schedule_stops_the_launch_before_the_run(tmp_path, capfd):
    sc = scenario(tmp_path / "bad.toml", "bad", 5.0, """
[[inject]]
at = 1.0
kind = "pmu_nan"
area = "A2"
pmu = "B1"
duration = 1.0
""")
    r = run(tmp_path, "bad", sc, 5.0)
    assert r["rc"] == 4
    err = capfd.readouterr().err
    assert "no PMU 'B1' in area A2" in err
    assert not (tmp_path / "bad" / "timeseries.csv").exists()


# ---------------------------------------------------------------------------------------- recorder
def test_recorder_output_survives_a_kill(tmp_path):
    """SIGKILL in the middle of writing: every row written before is readable and complete."""
    code = f"""
import os, signal, types, logging
import numpy as np
from bus_schemas import Trace
from gridmpc.runtime.recorder import RecorderProcess
ctx = types.SimpleNamespace(cfg=types.SimpleNamespace(run=types.SimpleNamespace(out={str(tmp_path)!r})))
rec = RecorderProcess(ctx, logging.getLogger())
cols = ("t", "a", "b")
for k in range(50):
    rows = np.column_stack([np.arange(k * 10, k * 10 + 10) * 0.01, np.full(10, k), np.full(10, -k)])
    rec.on_trace(Trace(sender="plant", seq=k + 1, t_meas=float(rows[-1, 0]), t_send=0.0, columns=cols,
                       data=rows.ravel()))
os.kill(os.getpid(), signal.SIGKILL)
"""
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == -signal.SIGKILL
    d = read_csv(tmp_path / "timeseries.csv")
    assert d["t"].size == 500 and np.array_equal(d["a"], np.repeat(np.arange(50), 10))


# ---------------------------------------------------------------------------------------- chaos
def test_seeded_chaos_run_survives_and_beats_pss_alone(tmp_path, ps70):
    from gridmpc.faults import random_schedule, to_toml_rows

    areas = {"A1": ["B1", "B9", "B70"], "A2": ["B2", "B8", "B27"]}
    specs = random_schedule(2026, 14, 1.0, 17.0, areas, ["A1", "A2"], lines=["1-27"])
    assert len(specs) >= 10 and len({s.kind for s in specs}) >= 10
    sc = scenario(tmp_path / "chaos.toml", "chaos", 20.0, to_toml_rows(specs))
    r = run(tmp_path, "chaos", sc, 20.0)
    assert r["rc"] == 0
    s, ts = r["summary"], r["ts"]
    assert s["complete"] and len(s["faults"]) == len(specs) and all(f["accepted"] for f in s["faults"])
    survived(r)                                                # every process (restarted ones too) got to the end
    om = np.column_stack([v for k, v in ts.items() if k.startswith("omega_G")])
    assert np.max(np.abs(om[ts["t"] > 18.0] - 1.0)) < 5e-4     # the loop is stable: the swing has died out
    assert s["J_omega"] < none_J(ps70, sc, 20.0)               # none sees the same grid faults (line trips)


# ---------------------------------------------------------------------------------------- forged commands
def test_forged_and_replayed_commands_are_rejected_and_counted(tmp_path):
    """Well-formed commands that must not be applied: another area's controller writing on ctrl/A1,
    A1's id with a sequence number that goes back, a command whose area disagrees with its key."""
    import zenoh

    from bus_schemas import ControlCommand, Keys

    bg = BackgroundLaunch(tmp_path / "run", "--scenario", scenario(tmp_path / "bg.toml", "bg", 20.0, ""))
    try:
        rcfg = bg.config()
        k = Keys(rcfg.run.id)
        conf = observer_config(rcfg)
        names = tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",)
        evil = np.full(8, 0.1)

        def cmd(sender, seq, area="A1"):
            return ControlCommand(sender=sender, seq=seq, t_meas=0.0, t_send=0.0, area=area, u=evil[:8 if area == "A1" else 9],
                                  input_names=names if area == "A1" else tuple(f"exc_G{g}" for g in range(1, 10)),
                                  mode="mpc", answers=0.0).pack()
        with zenoh.open(conf) as s:
            alive = set()
            tok = s.liveliness().declare_subscriber(k.alive_all(), lambda smp: alive.add(k.parse_alive(str(smp.key_expr))),
                                                   history=True)
            for _ in range(600):
                if {"plant", "wams", "A1", "A2", "recorder", "launcher"} <= alive:
                    break
                time.sleep(0.05)
            tok.undeclare()
            time.sleep(0.5)
            for _ in range(10):
                s.put(k.ctrl("A1"), cmd("A2", 2**62))          # another controller's id on A1's key
                s.put(k.ctrl("A1"), cmd("A1", 1))              # A1's id, sequence far behind A1's own
                s.put(k.ctrl("A2"), cmd("A1", 2**62))          # key says A2, message says A1
                time.sleep(0.02)
        # the run goes on until the WAMS's status has counted all thirty
        s = bg.until(lambda s: s["processes"]["wams"].get("drop_ctrl_auth_format") == 30,
                     what="the thirty forged commands counted")
    finally:
        bg.stop()
    pr = s["processes"]
    # unsigned, they are refused by the WAMS before anything of them is read (tests/security has
    # the signed forgeries: other keys, replays, a relaying WAMS)
    assert pr["plant"].get("rejected_sender", 0) == pr["plant"].get("rejected_seq", 0) == 0
    ts = read_csv(tmp_path / "run" / "timeseries.csv")
    assert not np.any(np.all(inputs(ts, A1_INPUTS) == 0.1, axis=1))   # never applied
