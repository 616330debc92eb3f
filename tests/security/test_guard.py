"""The do-no-harm guard at the actuators (gridmpc.runtime.guard): unit checks on synthetic signals, and
the forged square wave of issue 11 against a launch with message authentication switched off."""
from __future__ import annotations

import json
import time
import types

import numpy as np
import pytest

from gridmpc.runtime.guard import ActuatorGuard, parse_note

DT = 0.1


def guard(**kw):
    ps = types.SimpleNamespace(mac=types.SimpleNamespace(mac=np.array([1, 2])))
    spec = types.SimpleNamespace(name="A1", input_names=["exc_G1", "tcsc_1"], gen_index=np.array([0, 1]))
    return ActuatorGuard(ps, [spec], DT, **kw)


def drive(g, t_end, u_of, w_of, t0=0.0):
    """Commands u_of(t) every control instant, speeds w_of(t) (deviations of the two machines)."""
    applied = []
    for k in range(int(round(t0 / DT)), int(round(t_end / DT)) + 1):
        t = k * DT
        u = g.admit("A1", t, t, np.asarray(u_of(t), float))
        g.observe(t, 1.0 + np.asarray(w_of(t), float), {"A1": u})
        applied.append(u)
    return np.array(applied)


def test_a_damping_input_on_a_decaying_swing_never_trips():
    """The MPC's kind of action: the input follows the swing (coherent, saturating at first) while
    the swing decays after a fault."""
    g = guard()
    w = lambda t: 1e-3 * np.exp(-0.3 * t) * np.sin(2 * np.pi * 0.5 * t) * np.ones(2)
    u = lambda t: np.clip(-80 * w(t), -0.1, 0.1)
    drive(g, 30.0, u, w)
    assert g.trips == [] and g.notes == []


def test_a_square_wave_driving_a_growing_swing_trips_the_unit_and_ramps_it_out():
    g = guard(rate_limit=100.0)           # the energy criterion alone (no rate violations)
    sq = lambda t: 0.1 * np.sign(np.sin(2 * np.pi * 0.45 * t) + 1e-12) * np.ones(2)
    w = lambda t: 2e-5 * t * np.sin(2 * np.pi * 0.45 * t - 1.0) * np.ones(2)    # resonance: growing
    u = drive(g, 12.0, sq, w)
    assert g.trips, "no trip"
    first = g.trips[0]
    assert first["area"] == "A1" and "oscillation energy" in first["reason"] and first["t"] < 8.0
    k = int(round(first["t"] / DT))
    assert np.all(u[k + 6:] == 0.0)                                   # ramped out within 0.5 s, then locked out
    assert 0 < np.max(np.abs(u[k + 1:k + 5])) < 0.1 + 1e-12           # the ramp
    note = parse_note(g.notes[0])
    assert note["what"] == "tripped" and note["input"] in ("exc_G1", "tcsc_1")


def test_fast_changes_trip_on_the_rate_criterion():
    g = guard(rate_limit=1.5)
    sq = lambda t: 0.1 * np.sign(np.sin(2 * np.pi * 0.45 * t) + 1e-12) * np.ones(2)
    drive(g, 5.0, sq, lambda t: np.zeros(2))
    assert [tr["input"] for tr in g.trips] == ["exc_G1", "tcsc_1"]
    assert "rate of change" in g.trips[0]["reason"] and g.trips[1]["reason"] == "with exc_G1"   # the area goes too
    assert g.trips[0]["t"] == pytest.approx(2.3, abs=0.15)            # the second edge of 0.2 pu in 0.1 s


def test_commands_off_the_control_grid_trip_on_timing():
    g = guard()
    for k, ans in enumerate([0.1, 0.2, 0.2, 0.25, 0.3, 0.3]):
        g.admit("A1", 0.1 * (k + 1), ans, np.zeros(2))
    assert len(g.trips) == 2 and "timing" in g.trips[0]["reason"]


def test_a_tripped_unit_re_arms_after_the_quiet_time_or_by_the_operator():
    g = guard(rate_limit=1.5, quiet_s=2.0)
    sq = lambda t: 0.1 * np.sign(np.sin(2 * np.pi * 0.45 * t) + 1e-12) * np.ones(2)
    drive(g, 4.0, sq, lambda t: np.zeros(2))
    assert g.areas["A1"].tripped.all()
    u = drive(g, 7.0, lambda t: np.full(2, 0.05), lambda t: np.zeros(2), t0=4.1)   # quiet, steady commands
    assert not g.areas["A1"].tripped.any() and np.allclose(u[-1], 0.05)
    assert [parse_note(n)["what"] for n in g.notes].count("re-armed") == 2
    drive(g, 11.0, sq, lambda t: np.zeros(2), t0=7.1)
    assert g.areas["A1"].tripped.all()
    assert g.rearm("A1", "exc_G1", 11.0) and not g.rearm("A1", "exc_G1", 11.0) and not g.rearm("A9", "x", 11.0)
    assert g.areas["A1"].f.tolist() == [1.0, 1.0]                    # the operator re-arms the area


def test_a_disabled_guard_passes_everything():
    g = guard(enabled=False)
    sq = lambda t: 0.1 * np.sign(np.sin(2 * np.pi * 0.45 * t) + 1e-12) * np.ones(2)
    u = drive(g, 6.0, sq, lambda t: 1e-3 * t * np.ones(2))
    assert g.trips == [] and np.max(np.abs(u)) == 0.1


# ---------------------------------------------------------------------------------------- live


@pytest.mark.bus
@pytest.mark.slow
def test_forged_square_wave_without_authentication_is_stopped_by_the_guard(tmp_path):
    """Authentication off: a forger on the bus sends A1's Deliveries (sender wams, origin A1,
    sequence numbers above A1's), a +/-0.1 square wave at 0.45 Hz timed to the plant's clock, from
    t = 2 s to the end. The plant accepts them (nothing else stops them), the guard trips A1's units,
    ramps them out and keeps them out; the grid survives; Status notes and the summary name them."""
    import zenoh

    from bus_schemas import Delivery, Keys, decode
    from gridmpc.runtime.runconfig import RunConfig, load_run_config
    from tests.conftest import ThreadLaunch, observer_config

    from gridmpc.results import read_csv

    cfg = RunConfig()
    cfg.run.out = str(tmp_path / "run")
    cfg.run.duration = 14.0
    cfg.run.max_speed = 2.0
    cfg.bus.auth = False
    cfg.run.state = "ideal"        # the guard acts at the plant, whatever the controllers estimate
    cfg.run.guard_quiet_s = 5.0
    # generous wall deadlines (a loaded machine, or the plant's kernel compiled first): no speed dependence
    cfg.run.startup_s, cfg.run.timeout_s = 300.0, 60.0
    th = ThreadLaunch(cfg)
    rc = load_run_config(th.run_toml)
    k = Keys(rc.run.id)
    names = tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",)
    sent = []
    with zenoh.open(observer_config(rc)) as s:
        ticks = []
        sub = s.declare_subscriber(k.clock(), lambda smp: ticks.append(decode(smp.payload.to_bytes())))
        try:
            seq = 2**62
            last = -1.0
            end = time.monotonic() + 240
            while time.monotonic() < end:
                if not ticks:
                    time.sleep(0.005)
                    continue
                tick = ticks.pop(0)
                if tick.phase == "stop":
                    break
                t = tick.t_meas
                if t < 2.0 - 1e-9 or t <= last:
                    continue
                last = t
                u = 0.1 if np.sin(2 * np.pi * 0.45 * (t - 2.0)) >= 0 else -0.1
                seq += 1
                s.put(k.act("A1"), Delivery(sender="wams", seq=seq, t_meas=t, t_send=t, area="A1", answers=t,
                                            t_apply=t, lost=False, origin="A1", origin_seq=seq,
                                            u=np.full(8, u), input_names=names, mode="mpc").pack())
                sent.append(t)
        finally:
            sub.undeclare()
    assert th.join(timeout=240) == 0                                   # the plant ran to the end: no collapse
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert len(sent) > 50 and s["complete"]
    p = s["processes"]["plant"]
    assert p["guard_trips"] >= 8                                 # every input of A1
    trips = s["guard_trips"]
    a1 = [tr for tr in trips if tr["area"] == "A1"]
    assert {tr["input"] for tr in a1} == set(names) and max(tr["t"] for tr in a1) < 7.0
    # A2's MPC, answering the swing A1's forged inputs drive, is coherent with it too and may be taken
    # out with them (the guard cannot tell locally who drives a swing); it re-arms once all is quiet,
    # while A1's units, still sent the square wave, stay out
    for tr in (tr for tr in trips if tr["area"] == "A2"):
        assert any(r["area"] == "A2" and r["input"] == tr["input"] and r["t"] > tr["t"] for r in s["guard_rearms"])
    assert not [r for r in s["guard_rearms"] if r["area"] == "A1"]
    notes = [e["note"] for e in s["process_events"] if e["process"] == "plant"]
    assert any(n.startswith("guard: ") and "A1 exc_G16 tripped" in n for n in notes)
    ts = read_csv(tmp_path / "run" / "timeseries.csv")
    t_out = max(tr["t"] for tr in a1) + 0.6
    late = ts["t"] > t_out
    for name in names:
        col = "u_TCSC" if name == "tcsc_1" else f"u_G{name[5:]}"
        assert np.all(ts[col][late] == 0.0), col                  # locked out to the end
    om = np.column_stack([v for c, v in ts.items() if c.startswith("omega_G")])
    # the swing is dying out, not growing: after 12 s at most half of its amplitude in the 2 s after
    # the lockout (the attacker is paced by the wall clock, so the amplitude itself depends on load)
    after = np.max(np.abs(om[(ts["t"] > t_out) & (ts["t"] < t_out + 2.0)] - 1.0))
    assert np.max(np.abs(om[ts["t"] > 12.0] - 1.0)) < 0.5 * after
