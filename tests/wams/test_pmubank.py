"""The vectorized PMU bank against the per-PMU path: the same readings, number for number.

Two references: ``wams.pmu.PMU`` objects, one per PMU (the per-PMU path, a bank of one each),
and a scalar oracle written here from the documented formulas (the per-PMU ``PMU.measure`` as it
was before the bank, without faults): plain Python floats and ``math``, one PMU at a time."""
import cmath
import math

import numpy as np
import pytest

from wams.pmu import FLAG_INVALID, PMU, PMUConfig
from wams.pmubank import BLOCK, PMUBank


class ScalarPMU:
    """One PMU in scalar arithmetic (frequency from the angle difference, seeded noise)."""

    def __init__(self, cfg, f0=60.0, noise=0.0, seed=None):
        self.cfg, self.f0, self.noise = cfg, f0, noise
        self.rng = np.random.default_rng(seed)
        self.t_prev = None
        self.va_prev = self.dt_prev = 0.0
        self.f_est = None
        self.freq, self.rocof = f0, 0.0

    @staticmethod
    def mul(a: complex, re: float, im: float) -> complex:
        return complex(a.real * re - a.imag * im, a.real * im + a.imag * re)

    def measure(self, t, V, S, Sg, sigma=None):
        n, g = len(self.cfg.lines), self.cfg.gen is not None
        z = self.rng.standard_normal(2 + 2 * n + 2 * g)
        sigma = self.noise if sigma is None else sigma
        V, S = complex(V), [complex(x) for x in S]
        Sg = complex(Sg) if g else None
        if sigma > 0:
            s = sigma * math.sqrt(0.5)
            V = self.mul(V, 1.0 + s * z[0], s * z[1])
            S = [self.mul(x, 1.0 + s * z[2 + 2 * k], s * z[3 + 2 * k]) for k, x in enumerate(S)]
            if g:
                Sg = self.mul(Sg, 1.0 + s * z[-2], s * z[-1])
        vm, va = abs(V), math.atan2(V.imag, V.real)
        if math.isfinite(V.real) and math.isfinite(V.imag):
            if self.t_prev is None:
                self.t_prev, self.va_prev = t, va
                self.freq, self.rocof = self.f0, 0.0
            elif t - self.t_prev > 0:
                dt = t - self.t_prev
                d = (va - self.va_prev + math.pi) % (2 * math.pi) - math.pi
                f = self.f0 + d / (2 * math.pi * dt)
                rocof = 0.0 if self.f_est is None else (f - self.f_est) / (0.5 * (dt + self.dt_prev))
                self.t_prev, self.va_prev, self.dt_prev, self.f_est = t, va, dt, f
                self.freq, self.rocof = f, rocof
            freq, rocof = self.freq, self.rocof
        else:
            vm = va = freq = rocof = math.nan
        p, q = [x.real for x in S], [x.imag for x in S]
        vals = [vm, freq, rocof, *p, *q] + ([Sg.real, Sg.imag] if g else [])
        flags = 0 if all(math.isfinite(v) for v in vals) else FLAG_INVALID
        return dict(t=t, vm=vm, va=va, freq=freq, rocof=rocof, p=p, q=q,
                    gen_p=Sg.real if g else None, gen_q=Sg.imag if g else None, flags=flags)


def placement(rng, n=73):
    """n PMUs: generator PMUs without lines, bus PMUs with 0 to 4 lines, some with both."""
    out = []
    for i in range(n):
        bus = i + 1
        nl = int(rng.integers(0, 5)) if i % 3 else 0
        gen = i + 1 if i % 3 != 1 else None
        out.append(PMUConfig(f"P{i}", f"A{i % 5}", bus, tuple((bus, 200 + k) for k in range(nl)), gen))
    return out


def inputs(rng, cfgs, t):
    """Plant-like quantities at t: a 0.3-2 Hz swing on the angles, flows and unit outputs."""
    n = len(cfgs)
    ang = 0.3 * np.sin(2 * np.pi * (0.3 + 0.05 * np.arange(n)) * t) + np.linspace(-3, 3, n)
    V = (1.0 + 0.02 * rng.standard_normal(n)) * np.exp(1j * ang)
    nl = sum(len(c.lines) for c in cfgs)
    S = rng.standard_normal(nl) * 5 + 1j * rng.standard_normal(nl)
    ng = sum(c.gen is not None for c in cfgs)
    Sg = rng.uniform(1, 8, ng) + 1j * rng.standard_normal(ng)
    return V, S, Sg


def split(cfgs, S, Sg):
    out, k, g = [], 0, 0
    for c in cfgs:
        n = len(c.lines)
        out.append((S[k:k + n], Sg[g] if c.gen is not None else None))
        k += n
        g += c.gen is not None
    return out


def _get(r, key):
    return r[key] if isinstance(r, dict) else getattr(r, key)


def _eq(a, b) -> bool:
    return a == b or (a != a and b != b)      # NaN equal to NaN


def same(r, ref, what):
    for key in ("t", "vm", "va", "freq", "rocof", "gen_p", "gen_q", "flags"):
        a, b = _get(r, key), _get(ref, key)
        assert _eq(a, b), f"{what}: {key} {a!r} != {b!r}"
    for key in ("p", "q"):
        a, b = [float(x) for x in _get(r, key)], [float(x) for x in _get(ref, key)]
        assert len(a) == len(b) and all(_eq(x, y) for x, y in zip(a, b)), f"{what}: {key} {a} != {b}"


# times: uniform 60 frames/s, then a repeated stamp and a non-uniform stretch (> one noise block)
TIMES = [k / 60 for k in range(BLOCK + 12)] + [(BLOCK + 11) / 60] + [1.5 + 0.013 * k ** 1.3 for k in range(15)]


@pytest.mark.parametrize("noise", [0.0, 0.005])
def test_bank_equals_per_pmu_and_the_scalar_oracle(noise):
    rng = np.random.default_rng(11)
    cfgs = placement(rng, 40)
    seeds = [1000 + k for k in range(len(cfgs))]
    bank = PMUBank(cfgs, f0=60.0, noise_tve=noise, seeds=seeds)
    pmus = [PMU(c, f0=60.0, noise_tve=noise, seed=s) for c, s in zip(cfgs, seeds)]
    oracle = [ScalarPMU(c, 60.0, noise, s) for c, s in zip(cfgs, seeds)]
    for k, t in enumerate(TIMES):
        V, S, Sg = inputs(rng, cfgs, t)
        if k == 40:                   # bad data at a few PMUs: a NaN phasor, an infinite flow
            V[3] = complex(np.nan, 0.0)
            S[5] = np.inf
        got = bank.measure(t, V, S, Sg)
        assert len(got) == len(cfgs) and list(got) == [c.pmu_id for c in cfgs]
        for i, (c, (Si, Sgi)) in enumerate(zip(cfgs, split(cfgs, S, Sg))):
            ref = pmus[i].measure(t, V[i], Si, Sgi)
            orc = oracle[i].measure(t, V[i], Si, Sgi)
            r = got[c.pmu_id]
            same(r, ref, f"{c.pmu_id} at t={t} (PMU)")
            same(r, orc, f"{c.pmu_id} at t={t} (oracle)")
            assert (r.pmu_id, r.area, r.bus, r.line_ids) == (c.pmu_id, c.area, c.bus, c.line_ids)
        if k == 40:
            assert got["P3"].flags & FLAG_INVALID and math.isnan(got["P3"].vm)
            assert got.flags.sum() >= 2
    # the frequency estimate is a real one (the swing moves it) and finite after the bad frame
    assert np.isfinite(got.freq).all() and np.ptp(got.freq) > 0.01


def test_noise_only_when_needed_keeps_the_streams():
    """A bank whose noise is switched on late (per-PMU levels, as a noise fault does) draws the
    numbers the per-PMU path drew all along: the readings before are skipped, not lost."""
    rng = np.random.default_rng(3)
    cfgs = placement(rng, 9)
    bank = PMUBank(cfgs, seeds=range(9))
    orc = [ScalarPMU(c, 60.0, 0.0, s) for s, c in enumerate(cfgs)]
    for k in range(BLOCK + 20):
        t = k * 0.02
        V, S, Sg = inputs(rng, cfgs, t)
        sig = np.where(np.arange(9) % 2 == 0, 0.01, 0.0) if k >= 30 else None
        got = bank.measure(t, V, S, Sg, sigma=sig)
        for i, (c, (Si, Sgi)) in enumerate(zip(cfgs, split(cfgs, S, Sg))):
            same(got[c.pmu_id], orc[i].measure(t, V[i], Si, Sgi, None if sig is None else sig[i]), f"{c.pmu_id} {t}")


def test_readings_are_read_only_and_built_once():
    cfgs = [PMUConfig("B1", "A1", 1, ((1, 2), (1, 3))), PMUConfig("G1", "A1", 1, (), 1)]
    bank = PMUBank(cfgs)
    got = bank.measure(0.0, [1.0, cmath.rect(1.02, 0.1)], [1 + 1j, 2 - 1j], [5 + 1j])
    r = got["B1"]
    assert got["B1"] is r and "G1" in got and "X" not in got
    with pytest.raises(ValueError):
        r.p[0] = 0.0
    with pytest.raises(ValueError):
        got.vm[0] = 0.0
    assert got["G1"].gen_p == 5.0 and got["G1"].p.size == 0 and r.gen_p is None
    assert isinstance(got["G1"].vm, float) and isinstance(got["G1"].gen_q, float)


def test_bad_arguments():
    cfgs = [PMUConfig("B1", "A1", 1, ((1, 2),)), PMUConfig("G1", "A1", 1, (), 1)]
    bank = PMUBank(cfgs)
    with pytest.raises(ValueError, match="voltage"):
        bank.measure(0.0, [1.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="line flows"):
        bank.measure(0.0, [1.0, 1.0], [], [1.0])
    with pytest.raises(ValueError, match="unit outputs"):
        bank.measure(0.0, [1.0, 1.0], [1.0])
    with pytest.raises(ValueError, match="finite"):
        bank.measure(math.inf, [1.0, 1.0], [1.0], [1.0])
    with pytest.raises(ValueError, match="unique"):
        PMUBank([cfgs[0], cfgs[0]])
    with pytest.raises(ValueError, match="seeds"):
        PMUBank(cfgs, seeds=[1])
    with pytest.raises(ValueError, match="noise_tve"):
        PMUBank(cfgs, noise_tve=-1.0)
