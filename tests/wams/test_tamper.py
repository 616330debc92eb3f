"""Measurement faults the WAMS applies to frames and state snapshots in transit."""
import numpy as np
import pytest

from bus_schemas import FLAG_INVALID, FLAG_STALE, FLAG_UNLOCKED, AreaState, MeasurementSet, PMUFrame
from wams.tamper import MeasurementFaults


def frame(t, vm=1.02, p=(3.0,), pmu="B1", seq=1):
    return PMUFrame(sender="plant", seq=seq, t_meas=t, t_send=t, pmu_id=pmu, area="A1", bus=1, vm=vm, va=0.3,
                    freq=60.0, rocof=0.0, line_ids=("1-27",), p=np.array(p), q=np.array([0.5]))


def state(t, x=(1.0, 2.0, 3.0)):
    return AreaState(sender="plant", seq=1, t_meas=t, t_send=t, area="A1", x=np.array(x),
                     layout="0123456789abcdef", y=np.array([0.001]))


def test_no_fault_passes_frames_unchanged():
    mf = MeasurementFaults()
    f = frame(0.1)
    assert mf.frame(f) is f


def test_window_is_half_open_and_pmu_specific_wins_over_all():
    mf = MeasurementFaults()
    mf.set("A1", "*", "bias", 1.0, 2.0, 0.1)
    mf.set("A1", "B1", "bias", 1.0, 2.0, 0.5)
    assert mf.frame(frame(0.98)).vm == 1.02
    assert mf.frame(frame(1.0)).vm == pytest.approx(1.52)
    assert mf.frame(frame(1.0, pmu="B9")).vm == pytest.approx(1.12)
    assert mf.frame(frame(2.0)).vm == 1.02                       # until is excluded, then forgotten
    assert mf.applied["bias"] == 2


def test_dropout_and_nan_and_value():
    mf = MeasurementFaults()
    mf.set("A1", "B1", "dropout", 1.0, 1.1)
    assert mf.frame(frame(1.0)) is None
    mf.set("A1", "B1", "nan", 2.0, 2.1)
    f = mf.frame(frame(2.0))
    assert f.flags & FLAG_INVALID and f.vm == 0.0 and np.all(f.p == 0)     # placeholders: the wire has no NaN
    mf.set("A1", "B1", "value", 3.0, 3.1, -1e4)
    f = mf.frame(frame(3.0))
    assert f.vm == 1e4 and f.p[0] == -1e4 and f.flags == 0               # bad data looks like data


def test_freeze_repeats_last_good_frame_flagged_stale_and_fits_in_a_set():
    mf = MeasurementFaults()
    mf.frame(frame(0.98, vm=1.01, p=(2.0,)))
    mf.set("A1", "B1", "freeze", 1.0, 2.0)
    f = mf.frame(frame(1.0, vm=0.7, p=(9.0,), seq=5))
    assert f.vm == 1.01 and f.p[0] == 2.0 and f.flags & FLAG_STALE and f.t_meas == 1.0 and f.seq == 5
    MeasurementSet(sender="wams", seq=1, t_meas=1.0, t_send=1.0, area="A1", complete=True, missing=(), frames=(f,))
    assert MeasurementFaults().frame(frame(1.0)) is not None
    fresh = MeasurementFaults()
    fresh.set("A1", "B1", "freeze", 0.0, 2.0)
    assert fresh.frame(frame(1.0)) is None                         # nothing good to repeat yet


def test_noise_has_the_requested_rms():
    mf = MeasurementFaults(seed=3)
    mf.set("A1", "B1", "noise", 0.0, 1e9, 0.01)
    vm = np.array([mf.frame(frame(0.02 * k)).vm for k in range(4000)])
    # relative complex error of RMS 0.01: magnitude error RMS 0.01/sqrt(2)
    assert np.std(vm / 1.02 - 1) == pytest.approx(0.01 / np.sqrt(2), rel=0.05)


def test_timestamp_shift_flags_clock_unlocked():
    mf = MeasurementFaults()
    mf.set("A1", "B1", "timestamp", 1.0, 2.0, 0.4)
    f = mf.frame(frame(1.0))
    assert f.t_meas == pytest.approx(1.4) and f.flags & FLAG_UNLOCKED
    mf.set("A1", "B1", "timestamp", 1.0, 2.0, -5.0)
    assert mf.frame(frame(1.02)).t_meas == 0.0                     # never before the epoch


def test_state_faults():
    mf = MeasurementFaults(seed=1)
    mf.state(state(0.9, x=(1.0, 2.0, 3.0)))
    mf.set("A1", "STATE", "freeze", 1.0, 1.2)
    s = mf.state(state(1.0, x=(5.0, 6.0, 7.0)))
    assert s.t_meas == 1.0 and np.array_equal(s.x, [1.0, 2.0, 3.0])
    mf.set("A1", "STATE", "nan", 2.0, 2.2)
    assert mf.state(state(2.0)) is None
    mf.set("A1", "STATE", "noise", 3.0, 3.2, 0.1)
    s = mf.state(state(3.0))
    assert not np.array_equal(s.x, [1.0, 2.0, 3.0]) and np.all(np.abs(s.x - [1, 2, 3]) < 1.0)
    with pytest.raises(ValueError, match="does not apply to a state"):
        mf.set("A1", "STATE", "bias", 0.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="empty"):
        mf.set("A1", "B1", "dropout", 2.0, 1.0)


def test_has_windows_per_area():
    mf = MeasurementFaults()
    assert not mf.has_windows("A1")
    mf.set("A1", "STATE", "dropout", 1.0, 2.0)
    assert mf.has_windows("A1") and not mf.has_windows("A2")
    mf.active("A1", "STATE", 2.5)          # expired: forgotten
    assert not mf.has_windows("A1")
