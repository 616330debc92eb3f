"""The live operator view: what it makes of the bus's messages (no bus: messages built here), its
web server (page, plotly from the installed package, state, websocket), and a real browser
(headless Chromium driven by selenium) on the page of a running launch, checked against the bus."""
import json
import math
import shutil
import socket
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from bus_schemas import FLAG_INVALID, ControlCommand, FaultAck, FaultCommand, MeasurementSet, PMUFrame, Status, Trace
from gridmpc.runtime.dashboard import MODE_WINDOW as MODE_WINDOW_S
from gridmpc.runtime.dashboard import LiveView, _CleanView, make_app, plotly_js

# an overflow or an invalid value in the view (its mode meter) is a defect, not noise in the log
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

GENS = list(range(1, 17))
COLS = ["t"] + [f"omega_G{g}" for g in GENS] + [f"delta_G{g}" for g in GENS] + ["P_1_2", "Q_1_2", "P_9_8", "P_1_27"]


def swing_rows(t, zeta=0.02, f=0.5):
    """Plant rows: A2 (G1-G9) swinging against A1 at f Hz with damping zeta; P_1_2 follows."""
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    x = np.exp(-zeta * wn * t) * np.sin(2 * np.pi * f * t)
    rows = np.zeros((t.size, len(COLS)))
    rows[:, 0] = t
    a2 = np.array([g <= 9 for g in GENS])
    rows[:, 1:17] = 1.0 + 1e-3 * np.where(a2, x[:, None], -x[:, None])
    rows[:, 17:33] = 0.1 * np.where(a2, x[:, None], -x[:, None])
    rows[:, 33] = -1.0 + 0.3 * x
    rows[:, 35] = 0.1 * x
    rows[:, 36] = 0.05
    return rows


def feed_trace(view, t0, t1, **kw):
    seq = 0
    for a in np.arange(t0, t1 - 1e-9, 0.1):
        t = np.round(a + np.arange(1, 21) * 0.005, 6)
        rows = swing_rows(t, **kw)
        seq += 1
        view.on_message("trace", Trace(sender="plant", seq=seq, t_meas=float(t[-1]), t_send=float(t[-1]),
                                       columns=tuple(COLS), data=rows.ravel()))


def cmd(area, t, mode):
    return ControlCommand(sender=area, seq=int(t * 10) + 1, t_meas=t, t_send=t, area=area, u=np.zeros(2),
                          input_names=("exc_G1", "exc_G2"), mode=mode, answers=t)


@pytest.fixture(scope="module")
def view(ps70):
    from area_controller.areas import load_areas
    from plant.scenario import load_scenario

    v = LiveView(ps70, load_areas("paper70-2areas", ps70), load_scenario("fault-bus1"), ["A1", "A2"],
                 clock=lambda: 0.0)      # wall time stands still: no heartbeat is old in wall time
    feed_trace(v, 0.0, 12.0)
    for k in range(120):
        t = round(k * 0.1, 6)
        v.on_message("ctrl", cmd("A1", t, "mpc"))
        if t <= 6.0:
            v.on_message("ctrl", cmd("A2", t, "predicting" if t > 5.0 else "mpc"))
    v.on_message("status", Status(sender="A1", seq=1, t_meas=11.9, t_send=1.0, process="A1", state="running",
                                  counters={"qp_us_median": 420, "qp_us_p99": 900, "est_rejected": 2}, note=""))
    v.on_message("fault", FaultCommand(sender="injector", seq=1, t_meas=3.0, t_send=1.0, fault_id="x1",
                                       kind="pmu_dropout", params={"area": "A2", "pmu": "B2", "duration": 1.0}))
    v.on_message("fault_ack", FaultAck(sender="wams", seq=1, t_meas=3.2, t_send=1.0, fault_id="x1", accepted=True,
                                       reason="ok"))
    v.run_meter()
    return v


def test_the_view_shows_the_latest_values_and_the_controllers_states(view):
    s = view.snapshot()
    assert s["t"] == pytest.approx(12.0)
    assert set(s["strip"]["signals"]) == {"P_1_2", "P_9_8", "P_1_27", "dtheta_A1_A2"}
    assert s["latest"]["t"] == pytest.approx(12.0, abs=0.11)
    want = swing_rows(np.array([s["latest"]["t"]]))[0]
    assert s["latest"]["P_1_2"] == pytest.approx(want[33], abs=1e-9)
    # A1 answered every instant; A2 predicted, then stopped answering at 6 s: silent
    st = {c["name"]: c for c in s["controllers"]}
    assert st["A1"]["state"] == "ok" and st["A1"]["qp_ms"] == pytest.approx(0.42)
    assert st["A1"]["estimator"] == {"est_rejected": 2}
    assert st["A2"]["state"] == "silent" and st["A2"]["mode"] == "predicting"
    # the fault sent for "now" gets its owner's time; the scenario's events are on the timeline
    f = [e for e in s["timeline"] if e["kind"] == "fault"]
    assert f[0]["t"] == pytest.approx(3.2) and f[0]["accepted"] is True
    assert [e["t"] for e in s["timeline"] if e["kind"] == "event"] == [0.1, 0.15]
    from gridmpc.runtime.dashboard import _clean

    json.dumps(_clean(s), allow_nan=False)


def test_the_mode_meter_raises_the_alarm_on_a_lightly_damped_swing(view):
    s = view.snapshot()
    m = [x for x in s["modes"] if x["valid"]][0]
    assert m["freq_hz"] == pytest.approx(0.5, rel=0.01) and m["damping"] == pytest.approx(0.02, abs=0.003)
    assert m["alarm"] and s["alarm"]
    ok = LiveView(view.ps, view.areas, None, ["A1"], threshold=0.01)
    feed_trace(ok, 0.0, 12.0)
    ok.run_meter()
    assert not ok.snapshot()["alarm"] and ok.snapshot()["modes"][0]["valid"]


def test_a_predicting_controller_and_one_in_fallback():
    v = LiveView(None, None, None, ["A1", "A2"])
    feed_trace(v, 0.0, 1.5)
    v.on_message("ctrl", cmd("A1", 1.5, "predicting"))
    v.on_message("ctrl", cmd("A2", 1.5, "fallback"))
    v.on_message("ctrl", cmd("A2", 1.0, "mpc"))            # an older command does not override
    st = {c["name"]: c["state"] for c in v.snapshot()["controllers"]}
    assert st == {"A1": "predicting", "A2": "fallback"}
    assert v.snapshot()["strip"]["speeds"].keys() == {"omega_coi_all"}


# bus frequencies of a known mode: A2's buses swing against A1's (60 Hz + gain * dx/dt of the swing)
FREQ_GAIN = {("A1", 1): -0.004, ("A1", 2): -0.002, ("A2", 30): 0.006, ("A2", 31): 0.003}


def feed_pdc(view, t0, t1, x, invalid_bus=None, dt=1 / 60):
    """MeasurementSets of both areas at 60 frames/s: bus frequency 60 + gain x(t) [Hz]."""
    seq = 0
    for t in np.round(np.arange(t0, t1 - 1e-9, dt) + dt, 6):
        for area in ("A1", "A2"):
            seq += 1
            fr = tuple(PMUFrame(sender="plant", seq=seq, t_meas=float(t), t_send=float(t), pmu_id=f"B{b}", area=area,
                                bus=b, vm=1.0, va=0.0, freq=float(60.0 + g * x(t)), rocof=0.0,
                                flags=FLAG_INVALID if b == invalid_bus else 0)
                       for (a, b), g in FREQ_GAIN.items() if a == area)
            view.on_message("pdc", MeasurementSet(sender="wams", seq=seq, t_meas=float(t), t_send=float(t), area=area,
                                                  complete=True, missing=(), frames=fr))


def test_bus_frequencies_are_mode_meter_channels_with_the_mode_shape_across_the_buses():
    """A 0.5 Hz swing at 2 % on the ties and on four buses' frequencies (A2's against A1's, gains
    known): the meter takes the frequencies as channels, finds the mode, and its shape over the
    buses has the gains' ratios and A2 in antiphase with A1; a bus whose frames are all invalid is
    no channel."""
    zeta, f = 0.02, 0.5
    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)

    def x(t):
        return np.exp(-zeta * wn * t) * np.sin(2 * np.pi * f * t)
    v = LiveView(None, None, None, ["A1"], clock=lambda: 0.0)
    feed_trace(v, 0.0, 12.0)
    feed_pdc(v, 0.0, 12.0, x, invalid_bus=2)
    v.run_meter()
    s = v.snapshot()
    assert "3 bus frequencies" in s["mode_note"]
    m = [x for x in s["modes"] if x["valid"]][0]
    assert m["freq_hz"] == pytest.approx(0.5, rel=0.01) and m["damping"] == pytest.approx(0.02, abs=0.003)
    sh = s["mode_shape"]
    assert sh["buses"] == [1, 30, 31] and sh["areas"] == ["A1", "A2", "A2"]
    amp = dict(zip(sh["buses"], sh["amplitude_mhz"]))
    ph = dict(zip(sh["buses"], sh["phase_deg"]))
    # the amplitude at the window start of 1e3 * gain * x's envelope there (the window: the last 10 s)
    env = np.exp(-zeta * wn * (12.0 - MODE_WINDOW_S))
    for b, g in ((1, -0.004), (30, 0.006), (31, 0.003)):
        assert amp[b] == pytest.approx(1e3 * abs(g) * env, rel=0.02)
    assert abs(ph[30]) < 1.0 and abs(ph[31]) < 1.0 and abs(abs(ph[1]) - 180.0) < 1.0
    json.dumps(_CleanView(v).snapshot(), allow_nan=False)


def ambient_swing(T, f=0.5, zeta=0.06, fs=50.0, seed=4):
    """A second-order mode driven by white noise (exact discretization), at fs for T s."""
    import scipy.linalg as sl
    from scipy.signal import lfilter

    wn = 2 * np.pi * f / np.sqrt(1 - zeta ** 2)
    Ad = sl.expm(np.array([[0, 1], [-wn ** 2, -2 * zeta * wn]]) / fs)
    den = np.poly(np.linalg.eigvals(Ad)).real
    x = lfilter([0, 1], den, np.random.default_rng(seed).standard_normal(int(T * fs)))
    return np.arange(1, x.size + 1) / fs, x / np.std(x)


def test_the_ambient_estimate_finds_a_noise_driven_mode_in_the_live_data():
    """Ambient data (no disturbance: a mode of 0.5 Hz at 6 % driven by white noise) on the tie and
    the bus frequencies for 320 s: the ambient estimate over the last 300 s finds it (single seed;
    the spread over seeds of a 300 s window: about 1 % and 1.3 points), and says before 200 s that
    it needs more data."""
    t, x = ambient_swing(320.0)
    v = LiveView(None, None, None, ["A1"], clock=lambda: 0.0)

    def feed(a, b):
        k = (t > a) & (t <= b)
        rows = np.zeros((k.sum(), len(COLS)))
        rows[:, 0] = t[k]
        rows[:, 1:17] = 1.0
        rows[:, 33] = -1.0 + 0.05 * x[k]
        rows[:, 36] = 0.05
        for i in range(0, rows.shape[0], 10):
            r = rows[i:i + 10]
            v.on_message("trace", Trace(sender="plant", seq=i + 1, t_meas=float(r[-1, 0]), t_send=0.0,
                                        columns=tuple(COLS), data=r.ravel()))
        feed_pdc(v, a, b, lambda tt: np.interp(tt, t, x))
    feed(0.0, 100.0)
    v.run_ambient()
    assert v.snapshot()["ambient_note"].startswith("needs 200 s of data (has 100 s)")
    assert v.snapshot()["ambient_modes"] == []
    feed(100.0, 320.0)
    v.run_ambient()
    s = v.snapshot()
    valid = [m for m in s["ambient_modes"] if m["valid"]]
    assert valid, s["ambient_modes"]
    assert len(valid) == 1, s["ambient_modes"]        # the others are within the estimate's noise
    m = valid[0]
    assert m["freq_hz"] == pytest.approx(0.5, rel=0.03) and m["damping"] == pytest.approx(0.06, abs=0.03)
    assert not m["alarm"] and not s["alarm"]
    assert s["ambient_note"].startswith("20-320 s")


class Clock:
    """A wall clock the test moves."""

    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def status(process, t, state="running"):
    return Status(sender=process, seq=int(t * 10) + 1, t_meas=t, t_send=1.0, process=process, state=state,
                  counters={}, note="")


def states(v):
    return {c["name"]: (c["state"], c["why"]) for c in v.snapshot()["controllers"]}


def test_a_killed_controller_is_lost_and_stays_lost_after_the_run():
    """Its liveliness token goes while the run is going, with no "stopped" status of its own: lost
    (its last status still says "running"), also once the plant has stopped; the other one, which
    stops cleanly, is "stopped"; a restarted one (token back, commands again) is ok again."""
    clk = Clock()
    v = LiveView(None, None, None, ["A1", "A2"], clock=clk)
    v.set_alive({"plant", "A1", "A2"})
    feed_trace(v, 0.0, 3.0)
    for k in range(31):
        v.on_message("ctrl", cmd("A1", k * 0.1, "mpc"))
        v.on_message("ctrl", cmd("A2", k * 0.1, "mpc"))
    v.on_message("status", status("A2", 2.9))
    assert {n: s for n, (s, _w) in states(v).items()} == {"A1": "ok", "A2": "ok"}
    v.set_alive({"plant", "A1"})                   # A2 killed
    st = states(v)
    assert st["A2"] == ("lost", "liveliness token gone at t=3.00 s") and st["A1"][0] == "ok"
    assert v.status["A2"]["state"] == "running"    # what it said last
    v.on_message("status", status("A1", 3.0, "stopped"))
    v.on_message("status", status("plant", 3.0, "stopped"))
    v.set_alive({"plant"})                         # A1 ends cleanly after the plant's stop
    clk.now += 60.0
    st = states(v)
    assert st["A2"][0] == "lost" and st["A1"] == ("stopped", "")
    # a restart: the token is back and it answers again
    v2 = LiveView(None, None, None, ["A2"], clock=clk)
    v2.set_alive({"A2"})
    feed_trace(v2, 0.0, 2.0)
    v2.on_message("ctrl", cmd("A2", 2.0, "mpc"))
    v2.set_alive(set())
    assert states(v2)["A2"][0] == "lost"
    v2.set_alive({"A2"})
    assert states(v2)["A2"][0] == "ok"


def test_a_controller_nothing_is_heard_from_is_lost_only_when_old_in_sim_and_in_wall_time():
    """No liveliness information (or a hung process whose token stays): lost when its last command
    or status is more than LOST_SIM_S old in sim time and LOST_WALL_S in wall time; only one of the
    two is a slow plant (sim time stands) or a fast one (wall time short): silent, not lost."""
    from gridmpc.runtime.dashboard import LOST_SIM_S, LOST_WALL_S

    clk = Clock()
    v = LiveView(None, None, None, ["A1"], clock=clk)
    feed_trace(v, 0.0, 2.0)
    v.on_message("ctrl", cmd("A1", 2.0, "mpc"))
    clk.now += LOST_WALL_S + 1.0                   # wall time passes, the plant stands still
    assert states(v)["A1"][0] == "ok"
    feed_trace(v, 2.0, 2.0 + LOST_SIM_S + 1.0)     # sim time passes too
    assert states(v)["A1"] == ("lost", f"nothing heard for {LOST_WALL_S + 1:.1f} s ({LOST_SIM_S + 1:.1f} s of sim time)")
    v.on_message("status", status("plant", v.t, "stopped"))
    clk.now += 100.0
    assert states(v)["A1"][0] == "lost"            # it stays lost after the run
    w = LiveView(None, None, None, ["A1"], clock=clk)
    feed_trace(w, 0.0, 2.0)
    w.on_message("ctrl", cmd("A1", 2.0, "mpc"))
    feed_trace(w, 2.0, 2.0 + LOST_SIM_S + 1.0)     # sim time runs, wall time does not
    assert states(w)["A1"][0] == "silent"
    w.on_message("status", status("A1", w.t))      # a heartbeat: heard again
    clk.now += LOST_WALL_S + 1.0
    assert states(w)["A1"][0] == "silent"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_server_sends_the_page_plotly_the_state_and_live_snapshots(view):
    import uvicorn
    from websockets.sync.client import connect

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(make_app(_CleanView(view), rate=10.0), host="127.0.0.1", port=port,
                                           log_level="warning", ws="websockets-sansio", lifespan="off"))
    th = threading.Thread(target=server.run, daemon=True)
    th.start()
    try:
        base = f"http://127.0.0.1:{port}"
        for _ in range(200):
            try:
                page = urllib.request.urlopen(base + "/", timeout=5).read().decode()
                break
            except OSError:
                time.sleep(0.05)
        assert '<script src="/plotly.min.js">' in page and "chart-ties" in page
        js = urllib.request.urlopen(base + "/plotly.min.js", timeout=10).read()
        assert js == plotly_js().read_bytes()           # the installed package's file, not a copy
        state = json.loads(urllib.request.urlopen(base + "/api/state", timeout=5).read())
        assert state["latest"]["P_1_2"] == pytest.approx(view.snapshot()["latest"]["P_1_2"])
        with connect(f"ws://127.0.0.1:{port}/ws") as ws:
            a, b = json.loads(ws.recv(timeout=10)), json.loads(ws.recv(timeout=10))
        assert a["t"] == b["t"] == pytest.approx(12.0) and b["controllers"]
    finally:
        server.should_exit = True
        th.join(timeout=10)


def _chromium():
    """(chromium, chromedriver) paths, or a reason to skip."""
    pytest.importorskip("selenium", reason="selenium is a test-only dependency: pip install -e '.[test]'")
    c = shutil.which("chromium") or shutil.which("chromium-browser")
    d = shutil.which("chromedriver")
    if not c or not d:
        pytest.skip("headless Chromium is not installed (Debian: apt-get install -y chromium chromium-driver; "
                    ".ci/run installs them)")
    return c, d


@pytest.mark.bus
@pytest.mark.slow
def test_a_browser_shows_what_the_bus_carries(tmp_path):
    """During a short launch (held to real time) Chromium loads the page; once it shows live data,
    the tie flow it shows equals the Trace row of that time on the bus, and a controller's mode the
    ControlCommand of that time. Controller A2 is killed at 5 s (its last status says "running"):
    the page shows it lost, with the reason, and a banner; a screenshot is saved."""
    chromium, driver = _chromium()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    from gridmpc.runtime.bus import Bus
    from gridmpc.runtime.launcher import launch
    from gridmpc.runtime.runconfig import RunConfig, load_run_config

    port = free_port()
    cfg = RunConfig()
    cfg.run.out = str(tmp_path / "run")
    cfg.run.duration = 14.0
    cfg.run.max_speed = 1.0
    cfg.run.startup_s = 120.0       # the processes start slowly on a busy machine
    sc = tmp_path / "kill.toml"
    sc.write_text('extends = "fault-bus1"\nname = "kill-a2"\nduration = 14.0\n'
                  '[[inject]]\nat = 5.0\nkind = "proc_kill"\nprocess = "A2"\n')
    cfg.run.scenario = str(sc)
    res = {}
    # the plant's first step waits for the page to be connected (on a loaded machine the browser can
    # take longer to load plotly than the run lasts)
    th = threading.Thread(target=lambda: res.setdefault("rc", launch(cfg.validate(), progress=False, dashboard=port,
                                                                      dashboard_wait=240.0)))
    th.start()
    run_toml = tmp_path / "run" / "run.toml"
    for _ in range(600):
        if run_toml.exists():
            break
        time.sleep(0.05)
    rows, modes = {}, {}
    stop = threading.Event()

    def listen():
        with Bus(load_run_config(run_toml), "injector") as bus:     # a listener with the injector's key
            bus.subscribe(bus.keys.trace())
            bus.subscribe(bus.keys.ctrl_all())
            while not stop.is_set():
                got = bus.recv(timeout=0.1)
                if got is None:
                    continue
                kind, _k, msg, _tw = got
                if kind == "trace":
                    i = msg.columns.index("P_1_2")
                    for r in msg.rows:
                        rows[round(float(r[0]), 6)] = float(r[i])
                elif kind == "ctrl":
                    modes[(msg.area, round(msg.t_meas, 6))] = msg.mode
    lt = threading.Thread(target=listen, daemon=True)
    lt.start()
    opts = webdriver.ChromeOptions()
    opts.binary_location = chromium
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1400,1300"):
        opts.add_argument(a)
    browser = webdriver.Chrome(service=Service(driver), options=opts)
    browser.set_script_timeout(120)     # a loaded machine can hold the page's thread for a while

    def script(js):
        try:
            return browser.execute_script(js)
        except Exception:  # noqa: BLE001 - a script timeout on a busy machine: look again
            return None
    done = []

    def going():
        """The run is going, or ended less than a minute ago: on a loaded machine the page may
        still be drawing the last snapshots it got (it keeps them once the server is gone)."""
        if th.is_alive():
            return time.monotonic() < end
        done.append(time.monotonic())
        return loaded and time.monotonic() < min(end, done[0] + 60.0)
    try:
        seen = None
        loaded = False
        end = time.monotonic() + 300
        while going():
            if not loaded:           # the dashboard process may not be serving yet
                try:
                    browser.get(f"http://127.0.0.1:{port}/")
                    loaded = bool(browser.find_elements(By.ID, "chart-ties"))
                except Exception:  # noqa: BLE001 - connection refused: try again
                    loaded = False
                if not loaded:
                    time.sleep(0.5)
                    continue
            # read the cells in one script: the page rewrites its tables at every update
            got = script("""
                const c = document.getElementById("val-P_1_2"), m = document.getElementById("ctrl-A1-mode"),
                      st = document.getElementById("ctrl-A1-state");
                if (!c || !m || !st) return null;
                return [c.dataset.t, c.dataset.value, c.textContent, m.dataset.t, m.textContent, st.textContent];""")
            if got and all(x not in (None, "", "undefined", "null") for x in got) and float(got[0]) > 2.0:
                seen = (float(got[0]), float(got[1]), got[2], float(got[3]), got[4], got[5])
                break
            time.sleep(0.3)
        lost = None
        while seen is not None and going():
            got = script("""
                const st = document.getElementById("ctrl-A2-state"), why = document.getElementById("ctrl-A2-why"),
                      b = document.getElementById("lost"), t = document.getElementById("t-plant");
                if (!st || st.textContent !== "lost") return null;
                return [st.textContent, why ? why.textContent : "", b.textContent, b.style.display, t.textContent];""")
            if got:
                lost = got
                break
            time.sleep(0.3)
        browser.save_screenshot(str(tmp_path / "dashboard.png"))
        if seen is None:
            log = (tmp_path / "run" / "logs" / "dashboard.log")
            why = log.read_text()[-2000:] if log.exists() else "no dashboard log"
            conn = browser.find_elements(By.ID, "conn")
            try:
                console = [e["message"] for e in browser.get_log("browser")][-10:]
            except Exception:  # noqa: BLE001
                console = "-"
            pytest.fail(f"the page showed no live data (loaded: {loaded}; "
                        f"page says: {conn[0].text if conn else '-'}; console: {console}; dashboard log: {why})")
        t_shown, value, text, t_cmd, mode_text, state = seen
        assert (tmp_path / "dashboard.png").stat().st_size > 10_000
    finally:
        browser.quit()
        th.join(timeout=120)
        stop.set()
        lt.join(timeout=10)
    assert res.get("rc") == 5                # degraded: a controller was lost
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["controllers_lost"] == ["A2"]
    assert summary["processes"]["A2"]["state"] == "lost"
    assert summary["qp_solves"] >= summary["processes"]["A1"]["mpc_solves"] > 0     # the report's "QP solves"
    assert summary["processes"]["A2"]["last_reported_state"] in ("running", "degraded", "fallback")
    # the page said so while the run was going, and why
    assert lost is not None, "the page never showed A2 lost"
    state_text, why, banner, display, t_page = lost
    # (at the time of the data the view had then: on a loaded machine it lags the run, seconds at a
    # load average of 30, so that time is not checked against the kill's)
    assert why.startswith("liveliness token gone at t=")
    assert banner == "LOST: A2" and display != "none" and float(t_page) > 0.0
    # what the page showed is what the bus carried at that time
    t_key = round(t_shown, 6)
    assert t_key in rows, f"t={t_shown} not among the Trace rows on the bus"
    assert value == pytest.approx(rows[t_key], abs=1e-6)
    assert float(text.split()[0]) == pytest.approx(rows[t_key], abs=1e-5)
    assert modes[("A1", round(t_cmd, 6))] == mode_text
    assert state in ("ok", "predicting", "fallback", "silent", "stopped")
    assert not math.isnan(value)


def test_dashboard_input_errors_are_one_line(tmp_path, capsys):
    from gridmpc.cli import main

    def err(argv):
        assert main(argv) == 2
        e = capsys.readouterr().err
        assert e.startswith("error: ") and e.count("\n") == 1, e
        return e
    assert "--rate" in err(["dashboard", "--config", str(tmp_path / "run.toml"), "--rate", "50"])
    assert "--threshold" in err(["dashboard", "--config", str(tmp_path / "run.toml"), "--threshold", "5"])
    assert "--port" in err(["dashboard", "--config", str(tmp_path / "run.toml"), "--port", "70000"])
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        busy = s.getsockname()[1]
        assert "not free" in err(["dashboard", "--config", str(tmp_path / "run.toml"), "--port", str(busy)])
        assert "not free" in err(["launch", "-q", "--duration", "1", "--dashboard", str(busy), "--out", str(tmp_path / "o")])
    assert "--dashboard-wait" in err(["launch", "-q", "--duration", "1", "--dashboard-wait", "5", "--out", str(tmp_path / "o")])
    assert "--dashboard-wait" in err(["launch", "-q", "--duration", "1", "--dashboard", str(free_port()),
                                      "--dashboard-wait", "-1", "--out", str(tmp_path / "o")])
    err(["dashboard", "--config", str(tmp_path / "missing.toml"), "--port", str(free_port())])
