"""Every PMU of a placement measured in one vectorized call: frequency and ROCOF estimation and
noise as arrays, one reading set per reporting instant.

The numbers are those of :mod:`wams.pmu` (which measures one PMU as a bank of one and adds the
measurement faults): the same formulas, the same noise streams. Units: voltage magnitude and flows
in per unit (100 MVA base), angles in radians against the synchronously rotating reference at
``f0``, frequency in Hz, ROCOF in Hz/s, time in seconds.

Frequency per PMU: ``freq = f0 + wrap(va - va_prev) / (2 pi dt)`` between its consecutive readings
(the first reports ``f0``, ROCOF 0 until the second estimate; a time stamp not after its previous
one repeats the previous estimates; a non-finite phasor gives NaN and leaves the estimator as it
was). Noise: PMU ``i`` draws ``2 + 2 n_i (+ 2 on a generator PMU)`` standard normals from its own
``numpy.random.default_rng(seed_i)`` per reading, whether or not its noise is zero (the stream does
not depend on the noise level or fault windows); the bank draws them in blocks of readings, and
only once a PMU has noise, catching up on the readings before (a stream drawn in pieces is the
stream drawn at once). Errors: phasor ``V (1 + s z0 + j s z1)``, each flow and the unit's output
the same with their own normals, ``s = sigma / sqrt(2)``, ``sigma`` the RMS total vector error.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence

import numpy as np

from .pmu import FLAG_INVALID, PMUConfig, PMUReading

TWO_PI = 2.0 * math.pi
_SQRT_HALF = math.sqrt(0.5)
BLOCK = 64          # readings of noise drawn per PMU at a time


def _noisy(re: np.ndarray, im: np.ndarray, s: np.ndarray, zr: np.ndarray, zi: np.ndarray):
    """(re + j im)(1 + s zr + j s zi) in real arithmetic: each product and sum rounded on its own,
    the same in any array length (numpy's complex loops may fuse operations differently)."""
    a = 1.0 + s * zr
    b = s * zi
    return re * a - im * b, re * b + im * a


class PMUBank:
    """PMUs of one placement, measured together (see the module docstring)."""

    def __init__(self, configs: Sequence[PMUConfig], f0: float = 60.0, noise_tve: float = 0.0,
                 seeds: Sequence[int | None] | None = None):
        configs = list(configs)
        for c in configs:
            if not isinstance(c, PMUConfig):
                raise ValueError(f"configs must be PMUConfig, got {type(c).__name__}")
        ids = [c.pmu_id for c in configs]
        if len(set(ids)) != len(ids):
            raise ValueError("PMU ids in a bank must be unique")
        f0, noise_tve = float(f0), float(noise_tve)
        if not (math.isfinite(f0) and f0 > 0):
            raise ValueError(f"f0 must be finite and > 0, got {f0!r}")
        if not (math.isfinite(noise_tve) and noise_tve >= 0):
            raise ValueError(f"noise_tve must be finite and >= 0, got {noise_tve!r}")
        seeds = [None] * len(configs) if seeds is None else list(seeds)
        if len(seeds) != len(configs):
            raise ValueError(f"{len(configs)} PMUs but {len(seeds)} seeds")
        self.configs = configs
        self.ids = ids
        self.index = {p: i for i, p in enumerate(ids)}
        self.f0 = f0
        self.noise_tve = noise_tve
        self.n = n = len(configs)
        nl = np.array([len(c.lines) for c in configs], int)
        self.n_lines = int(nl.sum())
        ends = np.cumsum(nl)
        self.line_start = ends - nl                    # PMU i's flows: [line_start[i], line_start[i] + nl[i])
        self.line_end = ends
        self.line_owner = np.repeat(np.arange(n), nl)  # PMU of each flow
        self.is_gen = np.array([c.gen is not None for c in configs], bool)
        self.gen_pmus = np.flatnonzero(self.is_gen)    # PMUs with a unit, in order: S_gen's entries
        self.gen_slot = np.full(n, -1, int)
        self.gen_slot[self.gen_pmus] = np.arange(self.gen_pmus.size)
        self.line_ids = [c.line_ids for c in configs]
        # noise layout: PMU i draws m_i = 2 + 2 n_i + 2 g_i normals per reading
        self._m = 2 + 2 * nl + 2 * self.is_gen
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._z = np.zeros((0, int(self._m.sum())))   # drawn, not yet used: rows = readings
        self._z_from = 0                               # reading number of self._z's first row
        self._col = np.cumsum(self._m) - self._m       # PMU i's columns in a row of self._z
        self._count = 0                                # readings taken
        self.reset()

    def reset(self) -> None:
        """Forget the estimation history of every PMU (the next reading is a first reading)."""
        n = self.n
        self._t_prev = np.full(n, np.nan)      # NaN: no reading yet
        self._va_prev = np.zeros(n)
        self._dt_prev = np.zeros(n)
        self._f_est = np.full(n, np.nan)       # NaN: no angle-based estimate yet
        self._freq = np.full(n, self.f0)
        self._rocof = np.zeros(n)

    # ---------------------------------------------------------------------------------- noise
    def _normals(self) -> np.ndarray:
        """The normals of the current reading, one row (every PMU's columns, ``self._col``)."""
        end = self._z_from + self._z.shape[0]        # readings drawn for: [_z_from, end)
        if self._count >= end:
            rows = self._count + BLOCK - end           # the readings skipped since and a block ahead
            z = np.empty((rows, self._z.shape[1]))
            for rng, c, m in zip(self._rngs, self._col.tolist(), self._m.tolist()):
                z[:, c:c + m] = rng.standard_normal(rows * m).reshape(rows, m)
            self._z, self._z_from = z, end
        return self._z[self._count - self._z_from]

    # ---------------------------------------------------------------------------------- measurement
    def measure(self, t: float, V, S_lines=None, S_gen=None, sigma=None) -> "BankReadings":
        """Readings of every PMU at true time ``t`` [s]: ``V`` the bus voltage phasor of each PMU
        [pu], ``S_lines`` the complex flows of every configured line, PMU after PMU in config order,
        ``S_gen`` each generator PMU's unit output (in PMU order), ``sigma`` an RMS TVE per PMU
        (default: the bank's ``noise_tve``)."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        n = self.n
        V = np.asarray(V, complex).reshape(-1)
        if V.size != n:
            raise ValueError(f"expected {n} voltage phasors, got {V.size}")
        S = np.zeros(0, complex) if S_lines is None else np.asarray(S_lines, complex).reshape(-1)
        if S.size != self.n_lines:
            raise ValueError(f"expected {self.n_lines} line flows, got {S.size}")
        Sg = np.zeros(0, complex) if S_gen is None else np.asarray(S_gen, complex).reshape(-1)
        if Sg.size != self.gen_pmus.size:
            raise ValueError(f"expected {self.gen_pmus.size} unit outputs (generator PMUs), got {Sg.size}")
        if sigma is None:
            sig = np.full(n, self.noise_tve) if self.noise_tve > 0 else None
        else:
            sig = np.asarray(sigma, float).reshape(-1)
            if sig.size != n:
                raise ValueError(f"expected {n} noise levels, got {sig.size}")
            sig = sig if np.any(sig > 0) else None
        vr, vi = V.real.copy(), V.imag.copy()
        sr, si = S.real.copy(), S.imag.copy()
        gr, gi = Sg.real.copy(), Sg.imag.copy()
        if sig is not None:
            z = self._normals()
            s = sig * _SQRT_HALF
            on = sig > 0
            c = self._col
            nr, ni = _noisy(vr, vi, s, z[c], z[c + 1])
            vr, vi = np.where(on, nr, vr), np.where(on, ni, vi)
            if self.n_lines:
                j = np.arange(self.n_lines) - self.line_start[self.line_owner]   # position within its PMU
                col = c[self.line_owner] + 2 + 2 * j
                sl = s[self.line_owner]
                nr, ni = _noisy(sr, si, sl, z[col], z[col + 1])
                lon = on[self.line_owner]
                sr, si = np.where(lon, nr, sr), np.where(lon, ni, si)
            if self.gen_pmus.size:
                g = self.gen_pmus
                col = c[g] + self._m[g] - 2
                nr, ni = _noisy(gr, gi, s[g], z[col], z[col + 1])
                gr, gi = np.where(on[g], nr, gr), np.where(on[g], ni, gi)
        self._count += 1
        ok = np.isfinite(vr) & np.isfinite(vi)
        vm = np.hypot(vr, vi)
        va = np.arctan2(vi, vr)
        freq, rocof = self._estimate(t, va, ok)
        if not ok.all():
            vm[~ok] = va[~ok] = np.nan
        bad = ~(np.isfinite(vm) & np.isfinite(freq) & np.isfinite(rocof))
        if self.n_lines:
            cs = np.concatenate([[0], np.cumsum(~(np.isfinite(sr) & np.isfinite(si)))])
            bad |= cs[self.line_end] > cs[self.line_start]
        if self.gen_pmus.size:
            bad[self.gen_pmus] |= ~(np.isfinite(gr) & np.isfinite(gi))
        for a in (vm, va, freq, rocof, sr, si, gr, gi):
            a.setflags(write=False)
        return BankReadings(self, t, vm, va, freq, rocof, sr, si, gr, gi,
                            np.where(bad, FLAG_INVALID, 0).astype(np.int64))

    def _estimate(self, t: float, va: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Frequency and ROCOF of every PMU from its angle ``va`` (``ok``: a finite phasor)."""
        tp = self._t_prev
        first = ok & np.isnan(tp)
        dt = t - tp
        upd = ok & ~first & (dt > 0)
        if first.any():
            tp[first] = t
            self._va_prev[first] = va[first]
            self._freq[first] = self.f0
            self._rocof[first] = 0.0
        if upd.any():
            d = (va[upd] - self._va_prev[upd] + math.pi) % TWO_PI - math.pi
            du = dt[upd]
            f = self.f0 + d / (TWO_PI * du)
            fe = self._f_est[upd]
            rocof = np.where(np.isnan(fe), 0.0, (f - fe) / (0.5 * (du + self._dt_prev[upd])))
            tp[upd] = t
            self._va_prev[upd] = va[upd]
            self._dt_prev[upd] = du
            self._f_est[upd] = f
            self._freq[upd] = f
            self._rocof[upd] = rocof
        freq = np.where(ok, self._freq, np.nan)
        rocof = np.where(ok, self._rocof, np.nan)
        return freq, rocof


class BankReadings(Mapping):
    """One reporting instant of a bank: arrays over its PMUs, and a read-only mapping PMU id ->
    :class:`wams.pmu.PMUReading` whose readings are built when first asked for. ``memo``: free for
    a consumer to keep what it derives from the instant once (``gridmpc.readings``)."""

    __slots__ = ("bank", "t", "vm", "va", "freq", "rocof", "p", "q", "gen_p", "gen_q", "flags", "_built", "memo")

    def __init__(self, bank: PMUBank, t, vm, va, freq, rocof, p, q, gen_p, gen_q, flags):
        self.bank, self.t = bank, t
        self.vm, self.va, self.freq, self.rocof = vm, va, freq, rocof
        self.p, self.q, self.gen_p, self.gen_q, self.flags = p, q, gen_p, gen_q, flags
        self._built: dict[str, PMUReading] = {}
        self.memo = None

    def reading(self, i: int) -> PMUReading:
        """PMU ``i``'s reading (its p, q: read-only views of the instant's arrays)."""
        b = self.bank
        c = b.configs[i]
        lo, hi = int(b.line_start[i]), int(b.line_end[i])
        g = int(b.gen_slot[i])
        r = object.__new__(PMUReading)     # the frozen dataclass filled directly, as wams.pmu does
        r.__dict__.update(pmu_id=c.pmu_id, area=c.area, bus=c.bus, t=self.t, vm=float(self.vm[i]),
                          va=float(self.va[i]), freq=float(self.freq[i]), rocof=float(self.rocof[i]),
                          line_ids=b.line_ids[i], p=self.p[lo:hi], q=self.q[lo:hi],
                          gen_p=None if g < 0 else float(self.gen_p[g]), gen_q=None if g < 0 else float(self.gen_q[g]),
                          flags=int(self.flags[i]))
        return r

    def __getitem__(self, pmu_id: str) -> PMUReading:
        r = self._built.get(pmu_id)
        if r is None:
            r = self._built[pmu_id] = self.reading(self.bank.index[pmu_id])
        return r

    def __iter__(self) -> Iterator[str]:
        return iter(self.bank.ids)

    def __len__(self) -> int:
        return self.bank.n

    def __contains__(self, pmu_id) -> bool:
        return pmu_id in self.bank.index
