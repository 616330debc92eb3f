"""Signed presence (gridmpc/runtime/bus.py): a liveliness token alone no longer makes a process present.

Real Zenoh sessions on loopback in this process: the run's processes as gridmpc Bus objects with
their key files, the stranger as a raw Zenoh session that holds no key of the run. Every check
waits for an event (the token or the forged claims seen and counted by the receiver), never for a
guessed time; the one expiry is of a one-second lease, awaited with a generous deadline.
"""
from __future__ import annotations

import json
import time

import pytest
import zenoh

from bus_schemas import Keys, Presence
from bus_schemas.auth import KeyRing, generate_keyrings, seal, write_keyrings
from gridmpc.runtime.bus import Bus
from gridmpc.runtime.launcher import free_ports
from gridmpc.runtime.runconfig import RunConfig

pytestmark = pytest.mark.bus
NAMES = ["plant", "wams", "recorder", "A1", "A2", "launcher", "injector", "operator"]


def wait_until(pred, timeout=30.0):
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


@pytest.fixture
def net(tmp_path):
    cfg = RunConfig()
    cfg.run.id = "presence"
    names = ["plant", "A1", "A2", "stranger"]
    cfg.bus.endpoints = {n: f"tcp/127.0.0.1:{p}" for n, p in zip(names, free_ports(len(names)))}
    write_keyrings(generate_keyrings(NAMES), tmp_path / "keys")
    cfg.bus.keys_dir = str(tmp_path / "keys")
    cfg.bus.presence_lease_s = 1.0
    cfg.validate()
    opened = []

    def bus(name):
        b = Bus(cfg, name)
        opened.append(b)
        return b

    conf = {"mode": "peer", "listen": {"endpoints": [cfg.bus.endpoints["stranger"]]},
            "connect": {"endpoints": [e for n, e in cfg.bus.endpoints.items() if n != "stranger"]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}}}
    stranger = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    yield cfg, bus, stranger
    for b in opened:
        b.close()
    stranger.close()


def forged_claims(k: Keys, name: str, epoch: str, a1: KeyRing, captured: bytes | None):
    """Every forged claim of ``name``'s presence a stranger (holding A1's keys for the last two) can make."""
    junk = KeyRing(me=name, epoch=epoch, send={r: bytes(32) for r in NAMES}, recv={})
    claim = Presence(sender=name, seq=0, t_meas=0.0, t_send=time.time(), process=name).pack()
    out = {"format": claim,                                               # unsigned
           "bad_tag": seal(junk, k.alive(name), claim, 2**62, time.time()),  # no key, a high counter
           "not_allowed": seal(a1, k.alive(name), claim, 2**62, time.time())}  # A1's key, about another
    if captured is not None:
        out["bad_tag_replayed"] = captured                               # A1's genuine claim, on another key
    return out


def test_a_strangers_token_and_claims_make_nobody_present(net):
    cfg, bus, stranger = net
    k = Keys(cfg.run.id)
    plant = bus("plant")
    plant.watch_alive()
    a1 = bus("A1")
    a1.declare_alive()
    assert plant.wait_for({"A1"}, 30.0)
    captured = []
    tap = stranger.declare_subscriber(k.alive("A1"), lambda s: captured.append(s.payload.to_bytes()))
    assert wait_until(lambda: captured)
    token = stranger.liveliness().declare_token(k.alive("A2"))       # A2 never joined
    try:
        assert wait_until(lambda: "A2" in plant._tokens)                # the plant has seen the token...
        forged = forged_claims(k, "A2", a1.ring.epoch, a1.ring, captured[-1])
        for raw in forged.values():
            stranger.put(k.alive("A2"), raw)
        want = {"drop_alive_auth_format": 1, "drop_alive_auth_bad_tag": 2, "drop_alive_auth_not_allowed": 1}
        assert wait_until(lambda: all(plant.counters().get(c, 0) >= n for c, n in want.items())), plant.counters()
        assert "A2" not in plant.alive and plant.alive >= {"A1"}        # ...and the claims, and A2 is not present
        assert plant.gone_for("A2") == 0.0
    finally:
        token.undeclare()
        tap.undeclare()


def test_a_strangers_token_does_not_keep_a_gone_process_present(net):
    """Zenoh counts tokens per key: with a stranger's copy of alive/A1 the plant never gets A1's
    DELETE. A1's signed goodbye ends its presence at once; a hung A1 (no goodbye, no claims) is gone
    when its lease (1 s here) runs out; replaying its old claims does not bring it back."""
    cfg, bus, stranger = net
    k = Keys(cfg.run.id)
    plant = bus("plant")
    plant.watch_alive()
    captured = []
    tap = stranger.declare_subscriber(k.alive("A1"), lambda s: captured.append(s.payload.to_bytes()))
    token = stranger.liveliness().declare_token(k.alive("A1"))
    try:
        a1 = bus("A1")
        a1.declare_alive()
        assert plant.wait_for({"A1"}, 30.0) and wait_until(lambda: captured)
        a1.close()                                   # a goodbye; the token stays (the stranger's copy)
        assert wait_until(lambda: "A1" not in plant.alive)
        assert "A1" in plant._tokens                 # no DELETE reached the plant: the goodbye did it
        tap.undeclare()                              # (the stranger's own puts would come back to it)
        tap = None
        old = list(captured)
        n = plant.counters().get("drop_alive_auth_replay", 0)
        for raw in old:                              # replays of every claim A1 made, the goodbye too
            stranger.put(k.alive("A1"), raw)
        assert wait_until(lambda: plant.counters().get("drop_alive_auth_replay", 0) >= n + len(old)), plant.counters()
        assert "A1" not in plant.alive
        # A1 restarts: present again (its counters continue upward from the wall clock)
        a1b = bus("A1")
        a1b.declare_alive()
        assert plant.wait_for({"A1"}, 30.0)
        # it hangs: no goodbye, no more claims; the stranger's token hides the loss of its own
        a1b._beating.set()
        a1b._claim_now.set()
        a1b._beat_thread.join(timeout=5.0)
        a1b._beat_thread = None
        a1b._token.undeclare()
        a1b._token = None
        assert wait_until(lambda: "A1" not in plant.alive, timeout=60.0)
        assert "A1" in plant._tokens and plant.gone_for("A1") > 0.0
    finally:
        token.undeclare()
        if tap is not None:
            tap.undeclare()


def test_nobody_can_make_a_present_process_go(net):
    """A forged goodbye (any key but A1's own) and a stranger's token going up and down leave A1
    present: a token's DELETE comes only when A1's own copy goes too."""
    cfg, bus, stranger = net
    k = Keys(cfg.run.id)
    plant = bus("plant")
    plant.watch_alive()
    a1 = bus("A1")
    a1.declare_alive()
    assert plant.wait_for({"A1"}, 30.0)
    a2 = KeyRing.load(f"{cfg.bus.keys_dir}/A2.key", "A2")
    junk = KeyRing(me="A1", epoch=a2.epoch, send={r: bytes(32) for r in NAMES}, recv={})
    bye = Presence(sender="A1", seq=0, t_meas=0.0, t_send=time.time(), process="A1", up=False).pack()
    stranger.put(k.alive("A1"), bye)
    stranger.put(k.alive("A1"), seal(junk, k.alive("A1"), bye, 2**62, time.time()))
    stranger.put(k.alive("A1"), seal(a2, k.alive("A1"), bye, 2**62, time.time()))
    for _ in range(3):
        stranger.liveliness().declare_token(k.alive("A1")).undeclare()
    want = {"drop_alive_auth_format": 1, "drop_alive_auth_bad_tag": 1, "drop_alive_auth_not_allowed": 1}
    assert wait_until(lambda: all(plant.counters().get(c, 0) >= n for c, n in want.items())), plant.counters()
    assert not plant.lost and "A1" in plant.alive


def test_without_auth_the_token_is_the_presence(net):
    cfg, bus, stranger = net
    cfg.bus.auth = False
    plant = bus("plant")
    plant.watch_alive()
    token = stranger.liveliness().declare_token(Keys(cfg.run.id).alive("A2"))
    try:
        assert plant.wait_for({"A2"}, 30.0)        # as before: unsigned tokens are believed
    finally:
        token.undeclare()
