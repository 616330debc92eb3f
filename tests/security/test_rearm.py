"""Re-arming the do-no-harm guard over the bus (``gridmpc rearm``, an OperatorCommand signed with
the run's operator key): a running launch whose guard is set to trip the legitimate MPC at once
(rate limit 0.02 pu/s, no quiet-time re-arm) is re-armed by the operator, while forged operator
commands (unsigned, no key, another process's key) are dropped and counted by the plant and move
nothing. Waits are for events in the recorder's summary (the trip, the counts), not for times."""
from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from bus_schemas import Keys, OperatorCommand
from bus_schemas.auth import KeyRing, seal
from tests.conftest import BackgroundLaunch, observer_config

ROOT = Path(__file__).resolve().parents[2]


def rearm(run_toml, *args):
    return subprocess.run([sys.executable, "-m", "gridmpc.cli", "rearm", "--config", str(run_toml), *args],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)


def _op(area="A1", cid="forged") -> bytes:
    return OperatorCommand(sender="operator", seq=1, t_meas=0.0, t_send=time.time(), command_id=cid,
                           action="rearm", area=area).pack()


@pytest.mark.bus
@pytest.mark.slow
def test_the_operator_rearms_the_guard_and_nobody_else_can(tmp_path, monkeypatch):
    monkeypatch.setenv("GRIDMPC_RUN_GUARD_RATE_LIMIT", "0.02")   # every process reads run.toml, then these
    monkeypatch.setenv("GRIDMPC_RUN_GUARD_QUIET_S", "3600")
    run = BackgroundLaunch(tmp_path / "run", "--scenario", "fault-bus1", max_speed=2.0)
    try:
        cfg = run.config()
        toml = tmp_path / "run" / "run.toml"
        s = run.until(lambda s: any(t["area"] == "A1" for t in s["guard_trips"]), what="A1's guard tripping")
        # forgeries first: none may re-arm A1
        k = Keys(cfg.run.id)
        keys = Path(cfg.bus.keys_dir)
        a2 = KeyRing.load(keys / "A2.key", "A2")
        injector = KeyRing.load(keys / "injector.key", "injector")
        junk = KeyRing(me="operator", epoch=a2.epoch, send={r: bytes(32) for r in a2.send}, recv={})
        import zenoh

        with zenoh.open(observer_config(cfg)) as z:
            for i in range(3):
                z.put(k.op(), _op())                                                   # unsigned
                z.put(k.op(), seal(junk, k.op(), _op(), 2**62 + i, time.time()))      # no key
                z.put(k.op(), seal(a2, k.op(), _op(), 2**62 + i, time.time()))        # a controller's key
                z.put(k.op(), seal(injector, k.op(), _op(), 2**62 + i, time.time()))  # the injector's key
            want = {"drop_op_auth_format": 3, "drop_op_auth_bad_tag": 3, "drop_op_auth_not_allowed": 6}
            s = run.until(lambda s: all(s["processes"]["plant"].get(c, 0) >= n for c, n in want.items()),
                          what="the plant counting the forged operator commands")
        assert not [r for r in s["guard_rearms"] if r["area"] == "A1"]
        assert s["processes"]["plant"].get("operator_rearms", 0) == 0
        # the operator: an unknown area is refused before anything is sent; sent anyway (signed with
        # the operator's key), the plant's bus drops it as naming an unknown area
        bad = rearm(toml, "--area", "A9")
        assert bad.returncode == 2 and "'A9' is not an area of this run (A1, A2)" in bad.stderr, bad.stderr
        operator = KeyRing.load(keys / "operator.key", "operator")
        with zenoh.open(observer_config(cfg)) as z:
            z.put(k.op(), seal(operator, k.op(), _op("A9"), time.time_ns() // 1000 - 10**6, time.time()))
            run.until(lambda s: s["processes"]["plant"].get("drop_op_unknown", 0) == 1, what="the unknown area counted")
        ok = rearm(toml, "--area", "A1", "--reason", "trip understood")
        assert ok.returncode == 0 and "accepted by the plant: A1 re-armed" in ok.stdout, ok.stdout + ok.stderr
        s = run.until(lambda s: any(r["area"] == "A1" and "operator command (trip understood)" in r["reason"]
                                    for r in s["guard_rearms"]), what="the re-arm in the record")
    finally:
        s = run.stop() or s
    p = s["processes"]["plant"]
    assert p["operator_rearms"] == 1 and p.get("rejected_operator", 0) == 0
    assert [(o["area"], o["acks"][0]["accepted"]) for o in s["operator_commands"]] == [("A1", True)]
    assert all("kind" in f for f in s["faults"])          # the answers are not listed as faults


def test_rearm_refuses_bad_input_and_a_run_without_authentication(tmp_path):
    from gridmpc.runtime.runconfig import RunConfig

    cfg = RunConfig()
    cfg.bus.auth = False
    cfg.run.out = str(tmp_path)
    cfg.write(tmp_path / "run.toml")
    r = rearm(tmp_path / "run.toml", "--area", "A1")
    assert r.returncode == 2 and r.stderr.startswith("error: ") and "authentication off" in r.stderr, r.stderr
    for bad in (["--area", "A/1"], ["--area", "A1", "--timeout", "0"]):
        r = rearm(tmp_path / "run.toml", *bad)
        assert r.returncode == 2 and r.stderr.startswith("error: ") and "Traceback" not in r.stderr, (bad, r.stderr)


def test_the_plant_refuses_what_it_cannot_rearm():
    """PlantProcess.on_operator on its own (the bus has verified the signature): nothing tripped,
    another signer, an unknown area, a run without authentication: refused, with the reason."""
    import types

    import numpy as np

    from gridmpc.runtime.guard import ActuatorGuard
    from gridmpc.runtime.plant_proc import PlantProcess

    ps = types.SimpleNamespace(mac=types.SimpleNamespace(mac=np.array([1, 2])))
    spec = types.SimpleNamespace(name="A1", input_names=["exc_G1", "tcsc_1"], gen_index=np.array([0, 1]))
    acks, sched = [], []
    p = PlantProcess.__new__(PlantProcess)
    p.driver = types.SimpleNamespace(sim=types.SimpleNamespace(t=3.0), schedule=lambda a, t, u: sched.append((a, t)))
    p.guard = ActuatorGuard(ps, [spec], 0.1)
    p.auth, p.u_cmd, p.ramp = True, {"A1": np.zeros(2)}, {"A1": 1.0}
    p.counters, p.pending_notes = __import__("collections").Counter(), []
    p.log = types.SimpleNamespace(warning=lambda *a: None)
    p._fault_ack = lambda bus, fid, ok, why, count=True: acks.append((fid, ok, why))

    def op(area="A1", cid="c1"):
        return OperatorCommand(sender="operator", seq=1, t_meas=0.0, t_send=1.0, command_id=cid, action="rearm",
                               area=area)
    p.on_operator(None, op(cid="idle"), "operator")
    p.on_operator(None, op(cid="signer"), "A2")
    p.on_operator(None, op("A9", "area"), "operator")
    p.guard._trip("A1", 0, 2.5, "test")
    p.on_operator(None, op(cid="ok"), "operator")
    p.auth = False
    p.guard._trip("A1", 0, 3.0, "test")
    p.on_operator(None, op(cid="noauth"), None)
    assert [(f, ok) for f, ok, _ in acks] == [("idle", False), ("signer", False), ("area", False), ("ok", True),
                                              ("noauth", False)]
    why = {f: w for f, _, w in acks}
    assert "nothing tripped" in why["idle"] and "not by the operator" in why["signer"]
    assert "not an area" in why["area"] and "needs message authentication" in why["noauth"]
    assert p.counters["operator_rearms"] == 1 and p.counters["rejected_operator"] == 4 and sched == [("A1", 3.0)]
