"""The final line of a real-time launch says when the host did not keep real time (the plant's
``behind`` counter over its PMU intervals): the chain that ended a loaded real-time run (README,
Security, real time under load) starts there."""
from gridmpc.commands import BEHIND_SHARE, realtime_tail
from gridmpc.runtime.runconfig import RunConfig


def cfg(clock="realtime", duration=20.0):
    c = RunConfig()
    c.run.clock, c.run.duration = clock, duration
    c.wams.pmu_rate = 60
    return c


def summary(behind, **kw):
    return {"processes": {"plant": {"behind": behind}}, **kw}


def test_a_run_that_kept_real_time_says_nothing():
    n = 20 * 60
    assert realtime_tail(summary(int(BEHIND_SHARE * n)), cfg()) == ""
    assert realtime_tail({}, cfg()) == "" and realtime_tail(summary(10**6), cfg("lockstep")) == ""


def test_a_run_behind_the_wall_clock_says_so_counted_to_its_stop():
    # the loaded real-time run of the README: behind at 378 PMU intervals, stopped at 16.74 s
    t = realtime_tail(summary(378, stopped={"t": 16.743333}, duration_s=16.75), cfg())
    assert t.startswith("; REAL TIME NOT KEPT") and "378 of 1005 PMU intervals" in t and "--speed 1" in t
    assert "of 1200 PMU" in realtime_tail(summary(100), cfg())
