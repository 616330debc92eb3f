"""Attacks on a running `gridmpc launch` (lockstep, zero latency, message authentication on), in
peer mode on loopback and again through a Zenoh router the test starts (every process and the
attacker its clients; no access control there, so every forgery reaches its receivers), by a
process on the same host that joins the bus: every forgery of issue 11
(and forged presence: goodbyes, replayed claims) is
refused by the receiver it targets, counted there under its reason, and the run is exactly the
undisturbed one (J_omega and every column of the time series equal the same launch without the
attacker).

One distributed run carries every attack (at separate wall times while it goes on); each test
asserts on its summary. The attacker holds no key of the run except where it plays a compromised
process (A2's keys, the WAMS's keys), as an attacker who took over that process would.
"""
from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest

from bus_schemas import AreaState, ControlCommand, Delivery, Keys, Presence
from bus_schemas.auth import KeyRing, seal
from gridmpc.runtime.launcher import launch
from gridmpc.results import read_csv
from gridmpc.runtime.runconfig import RunConfig, load_run_config
from tests.conftest import ThreadLaunch, observer_config

pytestmark = [pytest.mark.bus, pytest.mark.slow]

N = 5                 # copies of each forgery
FLOOD = 10000         # payloads of each flood (pdc/A1 and ctrl/A2)
RSS_BOUND_MB = 30     # memory any process of the run may gain under the flood
DURATION = 20.0       # s of simulated time, held to 2x real time: room for the attacks
WINDOW = 2.0          # s: the run's auth_window_s
A1_NAMES = tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",)


def _command(sender="A1", area="A1", seq=2**62, u=0.1) -> ControlCommand:
    return ControlCommand(sender=sender, seq=seq, t_meas=0.0, t_send=0.0, area=area, u=np.full(8, u),
                          input_names=A1_NAMES, mode="mpc", answers=0.0)


def _delivery(seq=2**62) -> Delivery:
    return Delivery(sender="wams", seq=seq, t_meas=0.0, t_send=0.0, area="A1", answers=0.0, t_apply=0.0, lost=False,
                    origin="A1", origin_seq=seq, u=np.full(8, 0.1), input_names=A1_NAMES, mode="mpc")


def _state(layout: str, n: int, **kw) -> AreaState:
    return AreaState(sender=kw.pop("sender", "wams"), seq=2**62, t_meas=1.0, t_send=1.0, area="A1",
                     x=np.full(n, 1.02), layout=layout, **kw)


def rss_of(run_toml: Path) -> dict[str, float]:
    """Resident memory [MB] of every process of the run (its command line names run.toml)."""
    out = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            if str(run_toml).encode() not in cmd:
                continue
            name = cmd[cmd.index(b"--area") + 1].decode() if b"--area" in cmd else cmd[3].decode()
            rss = [ln for ln in Path(f"/proc/{pid}/status").read_text().splitlines() if ln.startswith("VmRSS:")]
            out[name] = int(rss[0].split()[1]) / 1024
        except (OSError, IndexError, ValueError):
            continue
    return out


class Attacker:
    """Joins the run's bus (peer, connected to every process) and sends the forgeries."""

    def __init__(self, run_toml: Path):
        import zenoh

        self.zenoh = zenoh
        self.cfg = load_run_config(run_toml)
        self.run_toml = run_toml
        self.k = Keys(self.cfg.run.id)
        keys = Path(self.cfg.bus.keys_dir)
        self.a2 = KeyRing.load(keys / "A2.key", "A2")          # a compromised controller
        self.wams = KeyRing.load(keys / "wams.key", "wams")    # a compromised WAMS
        epoch = self.a2.epoch                                  # not secret: in every envelope
        procs = ["plant", "wams", "recorder", "A1", "A2", "launcher", "injector"]
        junk = {r: bytes(32) for r in procs}
        self.forger = {who: KeyRing(me=who, epoch=epoch, send=junk, recv={}) for who in ("A1", "wams", "plant")}
        self.captured: dict[str, list] = {"ctrl": [], "act": [], "state": [], "alive": []}
        self.done: dict[str, float] = {}
        self.plant_t = 0.0
        self.capturing = True

    def run(self) -> None:
        zenoh, k = self.zenoh, self.k
        if self.cfg.bus.mode == "client":      # through the router, as its client
            conf = zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": self.cfg.bus.connect},
                                                       "scouting": {"multicast": {"enabled": False}}}))
        else:
            conf = observer_config(self.cfg)
        with zenoh.open(conf) as s:
            alive = set()
            subs = [s.liveliness().declare_subscriber(
                k.alive_all(), lambda smp: alive.add(k.parse_alive(str(smp.key_expr))), history=True)]
            for kind, key in (("ctrl", k.ctrl("A1")), ("act", k.act("A1")), ("state", k.dstate("A1")),
                              ("alive", k.alive("A1"))):
                subs.append(s.declare_subscriber(key, lambda smp, kind=kind: self._capture(kind, smp)))
            subs.append(s.declare_subscriber(k.status("plant"), self._plant_status))
            try:
                self._attack(s, alive)
            finally:
                for d in subs:
                    d.undeclare()

    def _capture(self, kind: str, smp) -> None:
        # genuine envelopes only: once the attack starts, this session's own puts come back here too
        if self.capturing:
            self.captured[kind].append((time.time(), smp.payload.to_bytes()))

    def _plant_status(self, smp) -> None:
        from bus_schemas import decode

        try:
            msg = decode(msgpack.unpackb(smp.payload.to_bytes(), raw=False)[5])
            self.plant_t = max(self.plant_t, msg.t_meas)
        except Exception:  # noqa: BLE001 - the observer reads, it does not verify
            pass

    def _attack(self, s, alive) -> None:
        k = self.k
        for _ in range(1200):
            if {"plant", "wams", "A1", "A2", "recorder", "launcher"} <= alive and len(self.captured["ctrl"]) >= 2 \
                    and len(self.captured["act"]) >= 2 and self.captured["state"] and self.captured["alive"]:
                break
            time.sleep(0.05)
        else:
            raise AssertionError("the run never got going")
        time.sleep(0.3)
        self.capturing = False
        st = msgpack.unpackb(self.captured["state"][0][1], raw=False)
        from bus_schemas import decode

        genuine_state = decode(st[5])
        layout, n = genuine_state.layout, genuine_state.x.size
        now = time.time
        for i in range(N):
            c = 2**62 + i
            # the newest genuine envelopes (well inside the time window): replays, A1's on A2's key
            ctrl_a1 = self.captured["ctrl"][-1][1]
            act_a1 = self.captured["act"][-1][1]
            s.put(k.ctrl("A1"), _command().pack())                                             # unsigned
            s.put(k.ctrl("A1"), seal(self.forger["A1"], k.ctrl("A1"), _command().pack(), c, now()))  # high counter, no key
            s.put(k.ctrl("A2"), ctrl_a1)                                                       # A1's, on A2's key
            s.put(k.ctrl("A1"), ctrl_a1)                                                       # replay
            s.put(k.ctrl("A1"), seal(self.a2, k.ctrl("A1"), _command("A2").pack(), c, now()))  # A2's key, A1's key expr
            s.put(k.act("A1"), seal(self.forger["wams"], k.act("A1"), _delivery().pack(), c, now()))   # delivery
            s.put(k.act("A1"), act_a1)                                                         # replayed delivery
            s.put(k.act("A1"), seal(self.a2, k.act("A1"), _delivery().pack(), c, now()))       # A2's key
            forged_inner = seal(self.forger["A1"], k.ctrl("A1"), _command().pack(), c, now())
            s.put(k.act("A1"), seal(self.wams, k.act("A1"), _delivery().pack(), c, now(), inner=forged_inner))
            s.put(k.dstate("A1"), seal(self.forger["wams"], k.dstate("A1"),                    # topology
                                       _state(layout, n, gens_out=("G12",)).pack(), c, now()))
            s.put(k.dstate("A1"), seal(self.a2, k.dstate("A1"), _state(layout, n).pack(), c, now()))
            s.put(k.state("A1"), seal(self.forger["plant"], k.state("A1"),                     # state values
                                      _state(layout, n, sender="plant").pack(), c, now()))
            bye = Presence(sender="A1", seq=0, t_meas=0.0, t_send=now(), process="A1", up=False).pack()
            s.put(k.alive("A1"), seal(self.forger["A1"], k.alive("A1"), bye, c, now()))        # A1 leaving
            s.put(k.alive("A1"), seal(self.a2, k.alive("A1"), bye, c, now()))                   # A2's key
            s.put(k.alive("A1"), self.captured["alive"][-1][1])                                # replayed claim
            time.sleep(0.05)
        self.done["forgeries"] = self.plant_t
        # outside the time window: A1's genuine command, signed more than WINDOW s ago (the window
        # is checked before the counter, so this is counted as "window", not as "replay")
        t0, old = self.captured["ctrl"][-1]
        while time.time() - t0 < WINDOW + 0.5:
            time.sleep(0.05)
        s.put(k.ctrl("A1"), old)
        self.done["window"] = self.plant_t
        # floods: unsigned payloads on ctrl/A2, forged-key sets on pdc/A1
        self.rss = [rss_of(self.run_toml)]
        bad_set = seal(self.forger["wams"], k.pdc("A1"), b"\x80", 1, now())
        p1 = s.declare_publisher(k.ctrl("A2"), congestion_control=self.zenoh.CongestionControl.BLOCK)
        p2 = s.declare_publisher(k.pdc("A1"), congestion_control=self.zenoh.CongestionControl.BLOCK)
        try:
            junk = _command("A2", "A2").pack()
            for _ in range(FLOOD):
                p1.put(junk)
                p2.put(bad_set)
        finally:
            p1.undeclare()
            p2.undeclare()
        self.rss.append(rss_of(self.run_toml))
        t_flood = self.plant_t
        end = time.monotonic() + 30
        while self.plant_t < t_flood + 2.0 and time.monotonic() < end:   # the receivers work through it
            time.sleep(0.05)
        self.rss.append(rss_of(self.run_toml))
        self.done["flood"] = self.plant_t


@pytest.fixture(scope="module")
def quiet(tmp_path_factory):
    """The undisturbed run: the same launch without the attacker (peer mode; lockstep with zero
    latency does not depend on the transport)."""
    tmp = tmp_path_factory.mktemp("quiet")
    q = RunConfig()
    # generous wall deadlines (a loaded machine, or the plant's kernel compiled first): no speed dependence
    q.run.startup_s, q.run.timeout_s = 300.0, 60.0
    q.run.out = str(tmp / "quiet")
    q.run.duration = DURATION
    assert launch(q.validate(), progress=False) == 0
    return {"summary": json.loads((tmp / "quiet" / "summary.json").read_text()),
            "ts": read_csv(tmp / "quiet" / "timeseries.csv")}


@contextlib.contextmanager
def transport(kind: str, cfg: RunConfig):
    """``peer``: the launch's own full mesh. ``router``: a Zenoh router this test starts (Python
    Zenoh in router mode, the same release as the zenohd image; pip's eclipse-zenoh ships no
    zenohd binary), no access control, every process and the attacker its clients."""
    if kind == "peer":
        yield
        return
    import zenoh

    from gridmpc.runtime.launcher import free_ports

    ep = f"tcp/127.0.0.1:{free_ports(1)[0]}"
    conf = {"mode": "router", "listen": {"endpoints": [ep]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    with zenoh.open(zenoh.Config.from_json5(json.dumps(conf))):
        cfg.bus.mode, cfg.bus.connect = "client", [ep]
        yield


@pytest.fixture(scope="module", params=["peer", "router"])
def attacked(request, tmp_path_factory, quiet):
    tmp = tmp_path_factory.mktemp(f"attacked-{request.param}")
    cfg = RunConfig()
    cfg.run.out = str(tmp / "run")
    cfg.run.startup_s, cfg.run.timeout_s = 300.0, 60.0
    cfg.run.duration = DURATION
    cfg.run.max_speed = 2.0
    cfg.bus.auth_window_s = WINDOW
    err: list = []
    with transport(request.param, cfg):
        th = ThreadLaunch(cfg)
        att = Attacker(th.run_toml)
        at = threading.Thread(target=lambda: _catch(att.run, err))
        at.start()
        at.join(timeout=300)
        rc = th.join(timeout=300)
    assert not err, err
    return {"rc": rc, "attacker": att, "transport": request.param,
            "quiet": quiet["summary"], "quiet_ts": quiet["ts"],
            "summary": json.loads((tmp / "run" / "summary.json").read_text()),
            "ts": read_csv(tmp / "run" / "timeseries.csv")}


def _catch(fn, err):
    try:
        fn()
    except BaseException as exc:  # noqa: BLE001 - reported by the fixture
        err.append(repr(exc))


def test_every_attack_happened_while_the_run_went_on(attacked):
    assert attacked["rc"] == 0 and attacked["summary"]["complete"]
    assert 0 < attacked["attacker"].done["flood"] < DURATION       # the plant was still running


def test_the_attacked_run_is_the_undisturbed_one(attacked):
    """J_omega, and every column of the time series, equal the same launch without the attacker
    (lockstep with zero latency is deterministic: equal to the last digit)."""
    s, q = attacked["summary"], attacked["quiet"]
    assert abs(s["J_omega"] - q["J_omega"]) <= 1e-9 * q["J_omega"]
    ts, qs = attacked["ts"], attacked["quiet_ts"]
    assert list(ts) == list(qs)
    for c in ts:
        np.testing.assert_allclose(ts[c], qs[c], rtol=0, atol=1e-9, err_msg=c)
    assert np.max(np.abs(ts["u_G10"])) > 1e-3          # the controllers did act


def test_forged_commands_never_reach_the_wams_s_links(attacked):
    w = attacked["summary"]["processes"]["wams"]
    assert w["drop_ctrl_auth_format"] == N + FLOOD       # unsigned (and the unsigned flood on ctrl/A2)
    assert w["drop_ctrl_auth_bad_tag"] == 2 * N          # no key, high counter; A1's envelope on A2's key
    assert w["drop_ctrl_auth_replay"] == N               # A1's own command again
    assert w["drop_ctrl_auth_not_allowed"] == N          # A2's genuine signature on ctrl/A1
    assert w["drop_ctrl_auth_window"] == 1               # signed too long ago
    assert w["drop_state_auth_bad_tag"] == N             # state values with the plant's name


def test_forged_deliveries_are_refused_by_the_plant(attacked):
    p = attacked["summary"]["processes"]["plant"]
    assert p["drop_act_auth_bad_tag"] == N               # no key
    assert p["drop_act_auth_replay"] == N                # a genuine delivery again
    assert p["drop_act_auth_not_allowed"] == N           # A2 writing act/A1
    assert p["drop_act_auth_inner_bad_tag"] == N         # the WAMS's own key, a command A1 did not sign
    pr = attacked["summary"]["processes"]
    # every genuine command applied, nothing else, and the high counters locked nobody out
    assert p["applied"] == pr["A1"]["tx_cmd"] + pr["A2"]["tx_cmd"] == pr["wams"]["rx_ctrl"]
    assert p.get("rejected_seq", 0) == p.get("rejected_sender", 0) == 0


def test_forged_snapshots_and_sets_are_refused_by_the_controller(attacked):
    a1 = attacked["summary"]["processes"]["A1"]
    assert a1["drop_dstate_auth_bad_tag"] == N           # a forged topology (G12 tripped)
    assert a1["drop_dstate_auth_not_allowed"] == N       # A2's key
    assert a1["drop_pdc_auth_bad_tag"] == FLOOD          # the flood of forged sets
    assert a1.get("stopped_gen_trip", 0) == 0 and a1["mode_mpc"] == a1["commands"]


def test_forged_presence_moves_nobody(attacked):
    """Forged goodbyes of A1 (no key; A2's key) and a replayed claim of A1's are refused by every
    watcher of presence, and A1 was never taken for gone."""
    for name in ("plant", "wams", "A2"):
        p = attacked["summary"]["processes"][name]
        assert p["drop_alive_auth_bad_tag"] == N and p["drop_alive_auth_not_allowed"] == N, (name, p)
        # the claim replayed is A1's newest before the attack, signed up to 2 s (lease / 5) earlier:
        # a replay of the counter, or (older than this run's 2 s window) outside the window
        assert p.get("drop_alive_auth_replay", 0) + p.get("drop_alive_auth_window", 0) == N, (name, p)
    assert attacked["summary"]["processes"]["plant"].get("silent", 0) == 0


def test_memory_under_the_flood_stays_bounded(attacked):
    before, during, after = attacked["attacker"].rss
    assert set(before) >= {"plant", "wams", "recorder", "A1", "A2"}
    for name, mb in before.items():
        assert during.get(name, mb) - mb < RSS_BOUND_MB and after.get(name, mb) - mb < RSS_BOUND_MB, \
            (name, before, during, after)
    print("RSS [MB] before / after the flood / 2 s later:",
          {n: (round(before[n]), round(during.get(n, 0)), round(after.get(n, 0))) for n in before})


def test_latency_statistics_count_only_genuine_commands(attacked):
    s = attacked["summary"]
    pr = s["processes"]
    for area in ("A1", "A2"):
        assert s["command_latency_ms"][area]["n"] == pr[area]["tx_cmd"]
    assert pr["recorder"]["drop_act_auth_bad_tag"] == N
