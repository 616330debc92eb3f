"""PDC: alignment, release rules, drop accounting, memory bound."""
import math

import pytest

from wams.pdc import PDC, AlignedSet

IDS = {"B1", "B2", "G1"}
P = 0.02


def make(**kw):
    return PDC(IDS, wait=0.05, period=P, **kw)


def test_complete_set_released_immediately():
    pdc = make()
    for i in ("G1", "B1"):
        assert pdc.push(i, 0.06, f"{i}@3", t_now=0.07)
    assert pdc.poll(0.07) == []
    pdc.push("B2", 0.06, "B2@3", t_now=0.071)
    (s,) = pdc.poll(0.071)
    assert isinstance(s, AlignedSet)
    assert s.complete and s.missing == () and s.t_meas == 0.06 and s.index == 3
    assert s.frames == {"G1": "G1@3", "B1": "B1@3", "B2": "B2@3"}
    assert s.t_first == 0.07
    assert pdc.poll(1.0) == [] and pdc.released_complete == 1 and pdc.released_partial == 0
    # several complete stamps in one poll all go out, oldest first
    for k in (5, 4, 6):
        for i in IDS:
            pdc.push(i, k * P, k, t_now=1.0)
    assert [s.index for s in pdc.poll(1.0)] == [4, 5, 6]


def test_timestamps_snap_to_grid():
    pdc = make()
    pdc.push("B1", 0.06 + P / 200, "a", 0.0)
    pdc.push("B2", 0.06 - P / 200, "b", 0.0)
    pdc.push("G1", 3 * 0.02, "c", 0.0)
    (s,) = pdc.poll(0.0)
    assert s.complete and s.t_meas == 0.06
    assert not pdc.push("B1", 0.08 + P / 50, "off", 0.0)
    assert not pdc.push("B1", math.nan, "nan", 0.0)
    assert pdc.bad_time == 2


def test_partial_after_wait_with_missing_ids():
    pdc = make()
    pdc.push("B2", 0.1, "x", t_now=1.00)
    pdc.push("G1", 0.1, "y", t_now=1.02)
    assert pdc.poll(1.04) == []
    assert pdc.next_deadline() == pytest.approx(1.05)
    (s,) = pdc.poll(1.05)
    assert not s.complete and s.missing == ("B1",) and set(s.frames) == {"B2", "G1"}
    assert pdc.released_partial == 1 and pdc.released_complete == 0
    assert pdc.next_deadline() is None


def test_newer_complete_releases_older_partial_first():
    pdc = make()
    pdc.push("B1", 0.00, "old", 0.0)
    pdc.push("B1", 0.02, "mid", 0.01)
    for i in IDS:
        pdc.push(i, 0.04, i, 0.02)
    out = pdc.poll(0.02)
    assert [s.t_meas for s in out] == [0.0, 0.02, 0.04]
    assert [s.complete for s in out] == [False, False, True]
    assert out[0].missing == ("B2", "G1")
    # a pending newer stamp is not released with them
    pdc.push("B1", 0.06, "new", 0.03)
    pdc.push("B2", 0.08, "newer", 0.03)
    for i in IDS:
        pdc.push(i, 0.10, i, 0.03)
    assert [s.t_meas for s in pdc.poll(0.03)] == [0.06, 0.08, 0.1]


def test_late_duplicate_unknown_dropped_and_counted():
    pdc = make()
    for i in IDS:
        pdc.push(i, 0.2, i, 0.0)
    assert pdc.push("B1", 0.22, "first", 0.0)
    assert not pdc.push("B1", 0.22, "second", 0.0)
    assert not pdc.push("X9", 0.22, "who", 0.0)
    pdc.poll(0.0)
    assert not pdc.push("B1", 0.2, "late", 0.01)   # stamp already released
    assert not pdc.push("G1", 0.18, "late", 0.01)  # older than a released stamp
    assert pdc.late == 2 and pdc.duplicate == 1 and pdc.unknown == 1
    pdc.push("B2", 0.22, "b", 0.01)
    pdc.push("G1", 0.22, "g", 0.01)
    (s,) = pdc.poll(0.01)
    assert s.frames["B1"] == "first" and s.complete
    st = pdc.stats()
    assert (st["late"], st["duplicate"], st["unknown"], st["released_complete"]) == (2, 1, 1, 2)


def test_latest():
    pdc = make()
    assert pdc.latest() is None
    for k in range(5):
        for i in IDS:
            pdc.push(i, k * P, k, k * P)
        pdc.poll(k * P)
    assert pdc.latest().t_meas == 0.08
    assert pdc.latest(0.05).t_meas == 0.04
    assert pdc.latest(0.06).t_meas == 0.06
    assert pdc.latest(-1.0) is None
    assert pdc.released_until == 0.08


def test_stale_buckets_dropped_and_memory_bounded():
    pdc = PDC(IDS, wait=0.05, period=P, horizon=0.5, max_pending=20)
    # nobody polls: stale stamps are discarded when newer ones arrive
    for k in range(100):
        pdc.push("B1", k * P, k, t_now=k * P)
        assert pdc.pending <= 26  # horizon 0.5 s of arrivals
    assert pdc.stale > 0
    assert pdc.push("B2", 0.0, "old", t_now=2.0) is False  # discarded stamp counts as late
    # hard cap on pending stamps
    pdc = PDC(IDS, wait=0.05, period=P, horizon=100.0, max_pending=20)
    for k in range(100):
        pdc.push("B1", k * P, k, t_now=0.0)
    assert pdc.pending == 20 and pdc.stale == 80
    (first, *_) = pdc.poll(1.0)
    assert first.index == 80


def test_prune_keeps_time_order():
    pdc = PDC(IDS, wait=0.05, period=P, horizon=0.5)
    pdc.push("B1", 0.10, "newer stamp, early arrival", t_now=0.0)
    pdc.push("B1", 0.08, "older stamp, late arrival", t_now=0.4)
    pdc.push("B1", 0.12, "x", t_now=0.6)  # stamp 0.10 is stale -> 0.08 must go too
    assert pdc.stale == 2 and pdc.pending == 1
    assert [s.t_meas for s in pdc.poll(1.0)] == [0.12]
    # several stale stamps: all of them and everything older go
    pdc = PDC(IDS, wait=0.05, period=P, horizon=0.5)
    pdc.push("B1", 0.10, "a", t_now=0.0)
    pdc.push("B1", 0.12, "b", t_now=0.05)
    pdc.push("B1", 0.08, "c", t_now=0.4)
    pdc.push("B1", 0.14, "d", t_now=0.6)
    assert pdc.stale == 3 and pdc.pending == 1 and pdc.released_until == 0.12


def test_max_lead_rejects_future_stamps():
    pdc = make(max_lead=0.1)
    assert not pdc.push("B1", 5.0, "future", t_now=1.0)
    assert pdc.push("B1", 1.0, "ok", t_now=1.0)
    assert pdc.future == 1


def test_wait_zero_releases_on_next_poll():
    pdc = PDC(IDS, wait=0.0, period=P)
    pdc.push("B1", 0.0, "a", 0.0)
    (s,) = pdc.poll(0.0)
    assert s.missing == ("B2", "G1")


@pytest.mark.parametrize("args", [(set(), 0.05, P), (IDS, -0.1, P), (IDS, 0.05, 0.0),
                                  (IDS, math.nan, P), ({"", "B1"}, 0.05, P)])
def test_validation(args):
    with pytest.raises(ValueError):
        PDC(*args)


def test_pending_times_oldest_first():
    pdc = make()
    assert pdc.pending_times() == []
    pdc.push("B1", 0.08, "x", t_now=0.08)
    pdc.push("B1", 0.06, "y", t_now=0.08)
    assert pdc.pending_times() == [0.06, 0.08]
    pdc.poll(1.0)
    assert pdc.pending_times() == []
