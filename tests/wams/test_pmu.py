"""PMU: frequency/ROCOF estimation, noise statistics, faults, placement parsing."""
import cmath
import math

import numpy as np
import pytest

from wams.pmu import (FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED, PMU, PMUConfig, PMUReading,
                      placement_from_dict)

DT = 0.02
CFG = PMUConfig("B1", "A2", 1, lines=((1, 2), (1, 27)), gen=None)
S0 = np.array([1.2 + 0.3j, -0.4 + 0.1j])


def run(pmu, angles, vm=1.02, S=S0, t0=0.0):
    return [pmu.measure(t0 + k * DT, cmath.rect(vm, a), S) for k, a in enumerate(angles)]


def test_reading_fields():
    r = PMU(CFG).measure(0.0, cmath.rect(1.03, 0.2), S0)
    assert isinstance(r, PMUReading)
    assert (r.pmu_id, r.area, r.bus, r.t) == ("B1", "A2", 1, 0.0)
    assert r.vm == pytest.approx(1.03) and r.va == pytest.approx(0.2)
    assert r.line_ids == ("1-2", "1-27")
    np.testing.assert_allclose(r.p, S0.real)
    np.testing.assert_allclose(r.q, S0.imag)
    assert (r.gen_p, r.gen_q, r.flags) == (None, None, 0)
    assert r.freq == 60.0 and r.rocof == 0.0  # first reading
    assert r.phasor == pytest.approx(cmath.rect(1.03, 0.2))
    with pytest.raises(ValueError):
        r.p[0] = 0.0  # read-only
    with pytest.raises(ValueError):
        PMU(CFG).measure(0.0, 1.0, S0[:1])


def test_frequency_offset_and_wraparound():
    n = 200  # 4 s at 0.5 Hz offset: the angle wraps twice
    ang = 2 * math.pi * 0.5 * DT * np.arange(n) + 3.0
    ang = np.angle(np.exp(1j * ang))  # wrapped into (-pi, pi] as a plant would report
    rs = run(PMU(CFG), ang)
    assert rs[0].freq == 60.0
    f = np.array([r.freq for r in rs[1:]])
    np.testing.assert_allclose(f, 60.5, rtol=0, atol=1e-9)
    np.testing.assert_allclose([r.rocof for r in rs[1:]], 0.0, atol=1e-6)
    # negative offset across the -pi/pi cut
    ang = np.angle(np.exp(1j * (-2 * math.pi * 1.5 * DT * np.arange(n) - 3.0)))
    f = np.array([r.freq for r in run(PMU(CFG), ang)[1:]])
    np.testing.assert_allclose(f, 58.5, atol=1e-9)


def test_rocof_of_linear_ramp():
    r0 = 0.3  # Hz/s
    t = DT * np.arange(100)
    ang = 2 * math.pi * (0.2 * t + 0.5 * r0 * t**2)
    rs = run(PMU(CFG), ang)
    assert rs[1].rocof == 0.0
    np.testing.assert_allclose([r.rocof for r in rs[2:]], r0, rtol=1e-6)
    # freq is the interval mean: f at the midpoint of the last interval
    mid = t[1:] - DT / 2
    np.testing.assert_allclose([r.freq for r in rs[1:]], 60.2 + r0 * mid, atol=1e-9)


def test_nonuniform_steps_and_repeated_time():
    pmu = PMU(CFG)
    ts = [0.0, 0.02, 0.05, 0.06, 0.06]
    for t in ts:
        r = pmu.measure(t, cmath.rect(1.0, 2 * math.pi * 0.1 * t), S0)
        if t > 0:
            assert r.freq == pytest.approx(60.1, abs=1e-9)
    assert r.rocof == pytest.approx(0.0, abs=1e-6)
    # ramp on a non-uniform grid: rocof is exact when divided by the spacing of interval midpoints
    pmu, r0 = PMU(CFG), -0.8
    for t in [0.0, 0.02, 0.05, 0.06, 0.1, 0.13]:
        r = pmu.measure(t, cmath.rect(1.0, 2 * math.pi * 0.5 * r0 * t * t), S0)
    assert r.rocof == pytest.approx(r0, rel=1e-6)


def test_noise_reproducible_and_statistics():
    sig, n = 0.01, 4000
    a = run(PMU(CFG, noise_tve=sig, seed=5), np.zeros(n))
    b = run(PMU(CFG, noise_tve=sig, seed=5), np.zeros(n))
    c = run(PMU(CFG, noise_tve=sig, seed=6), np.zeros(n))
    assert [r.vm for r in a] == [r.vm for r in b] and [r.vm for r in a] != [r.vm for r in c]
    V = np.array([r.phasor for r in a]) / 1.02
    tve = np.abs(V - 1.0)
    rms = math.sqrt(np.mean(tve**2))
    assert rms == pytest.approx(sig, rel=0.05)
    assert np.std(V.real) == pytest.approx(sig / math.sqrt(2), rel=0.05)
    S = np.array([r.p + 1j * r.q for r in a]) / S0
    assert math.sqrt(np.mean(np.abs(S - 1) ** 2)) == pytest.approx(sig, rel=0.05)
    assert np.mean(S.real) == pytest.approx(1.0, abs=3 * sig / math.sqrt(n))
    # without noise: exact values
    assert all(r.vm == pytest.approx(1.02, abs=1e-15) for r in run(PMU(CFG, seed=5), np.zeros(10)))


def _steady(pmu, t):
    return pmu.measure(t, cmath.rect(1.0, 0.1), S0)


def test_fault_dropout_expires():
    pmu = PMU(CFG)
    pmu.set_fault("dropout", until=0.1, start=0.04)
    rs = [_steady(pmu, k * DT) for k in range(8)]
    assert [r is None for r in rs] == [False, False, True, True, True, False, False, False]
    assert pmu.active_faults(0.2) == {}


def test_fault_freeze_repeats_last_good():
    pmu = PMU(CFG)
    good = pmu.measure(0.0, cmath.rect(1.0, 0.1), S0)
    pmu.set_fault("freeze", until=0.1)
    fr = pmu.measure(0.02, cmath.rect(0.9, 0.3), 2 * S0)
    assert fr.t == 0.02 and fr.flags == FLAG_STALE and fr.stale
    assert (fr.vm, fr.va, fr.freq) == (good.vm, good.va, good.freq)
    np.testing.assert_array_equal(fr.p, good.p)
    after = pmu.measure(0.1, cmath.rect(0.9, 0.3), 2 * S0)
    assert after.flags == 0 and after.vm == pytest.approx(0.9)
    # freeze with no history gives nothing
    p2 = PMU(CFG)
    p2.set_fault("freeze", until=1.0)
    assert _steady(p2, 0.0) is None


def test_fault_noise_extra_level():
    pmu = PMU(CFG, seed=1)
    pmu.set_fault("noise", until=100.0, value=0.05)
    vm = np.array([_steady(pmu, k * DT).vm for k in range(2000)])
    assert np.std(vm) == pytest.approx(0.05 / math.sqrt(2), rel=0.1)
    assert np.std([_steady(pmu, 100.0 + k * DT).vm for k in range(10)]) == 0.0


def test_fault_bias():
    pmu = PMU(CFG)
    pmu.set_fault("bias", until=0.05, value=0.1)
    r = _steady(pmu, 0.0)
    assert r.vm == pytest.approx(1.1)
    np.testing.assert_allclose(r.p, S0.real + 0.1)
    np.testing.assert_allclose(r.q, S0.imag)
    assert r.flags == 0
    assert _steady(pmu, 0.06).vm == pytest.approx(1.0)


def test_fault_nan():
    pmu = PMU(CFG)
    _steady(pmu, 0.0)
    pmu.set_fault("nan", until=0.05)
    r = _steady(pmu, 0.02)
    assert math.isnan(r.vm) and r.flags & FLAG_INVALID and not r.valid
    assert math.isfinite(r.va) and r.freq == pytest.approx(60.0)
    assert _steady(pmu, 0.06).flags == 0
    # the invalid frame is not what a later freeze repeats
    pmu.set_fault("nan", until=0.1)
    _steady(pmu, 0.08)
    pmu.set_fault("freeze", until=1.0)
    assert _steady(pmu, 0.2).vm == pytest.approx(1.0)


def test_fault_timestamp():
    pmu = PMU(CFG)
    _steady(pmu, 0.0)
    pmu.set_fault("timestamp", until=0.1, value=0.5)
    r = _steady(pmu, 0.02)
    assert r.t == pytest.approx(0.52) and r.flags == FLAG_TIME_UNLOCKED
    assert r.freq == pytest.approx(60.0)  # estimation uses the true time
    r = _steady(pmu, 0.1)
    assert r.t == 0.1 and r.flags == 0


def test_nonfinite_input_flags_invalid():
    pmu = PMU(CFG)
    r = pmu.measure(0.0, complex(math.nan, 0.0), S0)
    assert r.flags & FLAG_INVALID
    r = pmu.measure(0.02, 1.0, np.array([math.nan, 0.0]))
    assert r.flags & FLAG_INVALID and r.vm == 1.0


def test_fault_validation():
    pmu = PMU(CFG)
    with pytest.raises(ValueError):
        pmu.set_fault("melt", until=1.0)
    with pytest.raises(ValueError):
        pmu.set_fault("bias", until=1.0)
    with pytest.raises(ValueError):
        pmu.set_fault("noise", until=1.0, value=-0.1)
    with pytest.raises(ValueError):
        pmu.set_fault("dropout", until=math.nan)


def test_placement_from_dict():
    data = [{"id": "B1", "area": "A2", "bus": 1, "lines": [[1, 2], [1, 27]]},
            {"id": "G1", "area": "A2", "bus": 53, "gen": 1}]
    cfgs = placement_from_dict(data)
    assert cfgs[0] == CFG
    assert cfgs[1] == PMUConfig("G1", "A2", 53, (), 1)
    assert placement_from_dict({"pmu": data}) == cfgs
    assert placement_from_dict(data, buses=[1, 2, 27, 53], gens=[1], areas=["A2"]) == cfgs


@pytest.mark.parametrize("entry, msg", [
    ({"id": "B1", "area": "A2", "bus": 1, "colour": "red"}, "unknown keys"),
    ({"id": "B1", "area": "A2"}, "missing key"),
    ({"id": "B1", "area": "A2", "bus": 0}, "bus"),
    ({"id": "B1", "area": "A2", "bus": 1.5}, "bus"),
    ({"id": "B1", "area": "A2", "bus": True}, "bus"),
    ({"id": "B1", "area": "A2", "bus": 1, "lines": [[2, 3]]}, "does not start"),
    ({"id": "B1", "area": "A2", "bus": 1, "lines": [[1, 2, 3]]}, "pair"),
    ({"id": "B1", "area": "A2", "bus": 1, "lines": [[1, 1]]}, "far-end"),
    ({"id": "B1", "area": "A2", "bus": 1, "lines": [[1, 2], [1, 2]]}, "twice"),
    ({"id": "B1", "area": "A2", "bus": 1, "gen": 0}, "gen"),
    ({"id": "", "area": "A2", "bus": 1}, "pmu_id"),
])
def test_placement_bad_entries(entry, msg):
    with pytest.raises(ValueError, match=msg):
        placement_from_dict([entry])


def test_placement_duplicates_and_unknown_refs():
    e = {"id": "B1", "area": "A2", "bus": 1, "lines": [[1, 2]]}
    with pytest.raises(ValueError, match="duplicate"):
        placement_from_dict([e, dict(e)])
    with pytest.raises(ValueError, match="unknown bus 2"):
        placement_from_dict([e], buses=[1])
    with pytest.raises(ValueError, match="unknown area"):
        placement_from_dict([e], areas=["A1"])
    with pytest.raises(ValueError, match="unknown generator"):
        placement_from_dict([{"id": "G", "area": "A2", "bus": 5, "gen": 3}], gens=[1])
    with pytest.raises(ValueError):
        placement_from_dict("B1")
    with pytest.raises(ValueError):
        placement_from_dict({"pmus": []})


GEN = PMUConfig("G3", "A2", 55, gen=3)


def test_generator_pmu_unit_output():
    """A generator PMU reports the unit's output S = V conj(I) it is given (no rotor quantities),
    with the same relative noise as a line flow, the bias fault on gen_p, and needs S_gen."""
    Sg = 6.5 + 1.5j
    r = PMU(GEN).measure(0.0, cmath.rect(1.03, 0.2), S_gen=Sg)
    assert (r.gen_p, r.gen_q) == (6.5, 1.5) and r.line_ids == () and r.flags == 0
    with pytest.raises(ValueError, match="S_gen"):
        PMU(GEN).measure(0.0, 1.0)
    sig = 0.01
    pmu = PMU(GEN, noise_tve=sig, seed=3)
    rs = [pmu.measure(k * DT, 1.0, S_gen=Sg) for k in range(4000)]
    e = np.array([complex(r.gen_p, r.gen_q) for r in rs]) / Sg - 1
    assert math.sqrt(np.mean(np.abs(e) ** 2)) == pytest.approx(sig, rel=0.05)
    b = PMU(GEN)
    b.set_fault("bias", until=1.0, value=0.05)
    rb = b.measure(0.0, 1.0, S_gen=Sg)
    assert rb.gen_p == pytest.approx(6.55) and rb.gen_q == 1.5 and rb.vm == pytest.approx(1.05)
    n = PMU(GEN)
    assert n.measure(0.0, 1.0, S_gen=complex(np.nan, 0)).flags & FLAG_INVALID
