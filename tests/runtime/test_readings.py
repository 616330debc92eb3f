"""gridmpc.readings: a reporting instant of the in-process plant (a PMU bank's arrays) and the same
readings as separate frames (what a controller process receives) gather to the same arrays and
the same rule codes, bad data of every kind included; each code is the rule it names."""
import math

import numpy as np

from gridmpc.readings import FLAGGED, FUTURE, NONFINITE, PROBLEMS, RANGE, STALE, gather, problems, unit_range
from wams.pmu import FLAG_INVALID, PMUConfig
from wams.pmubank import PMUBank

CFGS = [PMUConfig("B1", "A1", 1, ((1, 2), (1, 3))), PMUConfig("G1", "A1", 1, (), 1),
        PMUConfig("B4", "A1", 4, ((4, 5),)), PMUConfig("G2", "A1", 4, (), 2),
        PMUConfig("B6", "A1", 6, ((6, 7), (6, 8), (6, 9))), PMUConfig("G3", "A1", 6, (), 3)]


def frame(V, S, Sg, t=0.5):
    bank = PMUBank(CFGS)
    return bank.measure(t, V, S, Sg)


def same(a, b):
    for k in ("present", "base", "ts", "V", "freq", "gen_S", "line_S"):
        x, y = getattr(a, k), getattr(b, k)
        assert np.array_equal(x, y, equal_nan=True), (k, x, y)


def test_bank_and_frames_gather_alike_with_bad_data():
    V = np.array([1.0, 1.01 * np.exp(0.2j), 2.5, complex(math.nan, 0), 1.0, 0.99])
    S = np.array([1 + 1j, 60 + 0j, 2 - 1j, 0.5j, complex(math.inf, 0), 3 + 0j])
    Sg = np.array([5 + 1j, 70 + 0j, 2 + 0j])
    fr = frame(V, S, Sg)
    as_frames = {k: fr[k] for k in fr}
    ids = ["B1", "G1", "B4", "G2", "B6", "G3", "X9"]
    lines = ["1-3", None, "4-5", None, "6-9", None, None]
    a = gather(fr, ids, lines, plan_cache={})
    b = gather(as_frames, ids, lines)
    same(a, b)
    code = problems(a, 0.5)
    assert np.array_equal(code, problems(b, 0.5))
    # B1: flow 60 pu > S_MAX; B4: vm 2.5 > VM_MAX; G2: NaN phasor (flagged invalid by the PMU);
    # B6: an infinite flow (flagged invalid); G1, G3 fine; X9 not in the set
    assert [PROBLEMS[c] for c in code] == ["range", "", "range", "flagged", "flagged", "", ""]
    assert fr["G2"].flags & FLAG_INVALID and fr["B6"].flags & FLAG_INVALID
    assert list(a.present) == [True] * 6 + [False]
    assert a.line_S[0] == S[1] and a.line_S[2] == S[2] and a.line_S[4] == S[5]
    assert a.V[1] == fr["G1"].vm * np.exp(1j * fr["G1"].va)
    # unit outputs: G1 5+1j fine, G2 70 pu out of range, bus PMUs have none
    assert list(unit_range(a)) == [True, False, True, True, True, False, True]


def test_stamps_codes_and_their_order():
    fr = frame(np.ones(6), np.ones(6), np.ones(3), t=0.5)
    ids = list(fr)
    g = gather(fr, ids, plan_cache={})
    assert not problems(g, 0.5).any()
    assert set(problems(g, 0.6).tolist()) == {STALE}
    assert set(problems(g, 0.4).tolist()) == {FUTURE}
    assert problems(g, None).tolist() == [0] * 6
    # the rules' order: flagged before a stamp, a stamp before non-finite and range
    g.base = np.array([FLAGGED, NONFINITE, RANGE, 0, 0, 0])
    assert problems(g, 0.6).tolist() == [FLAGGED, STALE, STALE, STALE, STALE, STALE]
    assert problems(g, 0.5).tolist() == [FLAGGED, NONFINITE, RANGE, 0, 0, 0]
