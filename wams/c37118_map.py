"""The project's PMU readings as C37.118.2 streams, and back.

One stream holds PMU blocks of the project's PMUs (a PDC-style stream: one data frame per reporting
instant, one block per PMU, each with its own IDCODE; the stream has its own IDCODE). A PMU's block
(``station_for``):

* station name = the PMU id (e.g. "B1", "G3"), IDCODE from the run's table (``default_idcodes``);
* phasors: "V" the bus voltage (positive sequence, phase-to-neutral RMS volts), then one current
  "I<b>-<k>" per measured line (amperes flowing from the bus into the line), I = conj(S / V);
* FREQ = the PMU's frequency [Hz] (actual frequency in the float format, mHz deviation from FNOM
  in the integer one), DFREQ = its ROCOF [Hz/s];
* on a generator PMU, what the reading carries about the unit (``GEN_KEYS``): with the unit's
  output ``gen_p + j gen_q`` [pu] (PMUs that measure the terminal current) a current phasor "IG"
  (amperes out of the unit into the bus, I = conj(S_gen / V)); with ``gen_speed`` [pu] and
  ``gen_angle`` [rad] passed through from the plant, two analogs "SPEED" and "ANGLE" (32-bit floats);
* STAT from the reading's flags (``c37118.flags_to_stat``); a PMU without a reading at an instant
  gets a block of no-data values with data error 10 ("absent data inserted").

Per unit <-> engineering units: 1 pu voltage = ``base_kv / sqrt(3)`` kV, 1 pu current =
``s_base_mva / (sqrt(3) base_kv)`` kA, so S [pu] = V [pu] conj(I [pu]) (the case's 100 MVA). The
integer format's PHUNIT factors give a range of 1.5 pu voltage and 30 pu current (16-bit words,
9.1 V and 0.15 A per bit at 345 kV): use the float format (default) wherever the controllers read
the values.

Time stamps: SOC + FRACSEC / TIME_BASE = ``epoch`` + the reading's time [s] (``epoch``: the UNIX
second of simulation time 0). The decoder maps them back (and onto the reporting grid when within
two TIME_BASE ticks of it). Angles are those of the plant's network solution, relative to the
synchronously rotating reference at f0: with an integer epoch and 50/60 Hz, the same as a PMU's
reference cosine synchronised to the second.
"""
from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields, replace

import numpy as np

from . import c37118 as c
from .pmu import FLAG_INVALID, FLAG_TIME_UNLOCKED, PMUConfig, PMUReading

SQRT3 = math.sqrt(3.0)
IDCODE_BASE = 1001
# what a generator PMU's reading says about its unit: its output (a current phasor in the stream)
# or, in the older reading, the plant's rotor speed and angle (two analogs)
GEN_OUTPUT = "gen_p" in {f.name for f in fields(PMUReading)}
GEN_KEYS = ("gen_p", "gen_q") if GEN_OUTPUT else ("gen_speed", "gen_angle")


@dataclass(frozen=True)
class StreamSettings:
    """How the run's PMUs are written as a C37.118.2 stream (see the module docstring)."""

    idcode: int = 1                # the stream's IDCODE
    epoch: int = 0                 # UNIX seconds of simulation time 0
    rate: int = 50                 # frames per second (DATA_RATE)
    base_kv: float = 345.0         # line-to-line base voltage [kV] of every bus
    s_base_mva: float = 100.0
    floats: bool = True            # 32-bit floats (else 16-bit integers) for phasors and FREQ/DFREQ
    polar: bool = True             # phasors as magnitude/angle (else real/imaginary)
    int_freq: bool = False         # FREQ/DFREQ as 16-bit integers even with float phasors
    time_base: int = 1_000_000
    f0: float = 60.0
    version: int = c.VERSION_2011

    def __post_init__(self):
        if not (isinstance(self.rate, int) or float(self.rate).is_integer()) or not 1 <= self.rate <= 32767:
            raise ValueError(f"C37.118 DATA_RATE is a whole number of frames per second, got {self.rate!r}")
        object.__setattr__(self, "rate", int(self.rate))
        if self.f0 not in (50.0, 60.0):
            raise ValueError(f"C37.118 FNOM is 50 or 60 Hz, got {self.f0!r}")
        if not (math.isfinite(self.base_kv) and self.base_kv > 0 and self.s_base_mva > 0):
            raise ValueError("base_kv and s_base_mva must be positive")
        if not (isinstance(self.epoch, int) and 0 <= self.epoch < 2**32):
            raise ValueError(f"epoch must be a UNIX second, got {self.epoch!r}")
        if not 1 <= self.idcode <= 65534:
            raise ValueError(f"stream IDCODE must be in 1..65534, got {self.idcode!r}")

    @property
    def v_base(self) -> float:
        """1 pu voltage [V], phase to neutral."""
        return self.base_kv * 1e3 / SQRT3

    @property
    def i_base(self) -> float:
        """1 pu current [A]."""
        return self.s_base_mva * 1e6 / (SQRT3 * self.base_kv * 1e3)


def make_reading(p: PMUConfig, t: float, V: complex, S_lines=(), gen: tuple[float, float] | None = None,
                 freq: float = 60.0, rocof: float = 0.0, flags: int = 0) -> PMUReading:
    """A reading of PMU ``p`` from given values (tests, benchmarks, replayed streams): ``gen`` is
    what a generator PMU's reading carries about its unit (``GEN_KEYS``)."""
    S = np.asarray(list(S_lines), dtype=complex).reshape(-1)
    pp, qq = S.real.copy(), S.imag.copy()
    pp.setflags(write=False)
    qq.setflags(write=False)
    r = object.__new__(PMUReading)
    g1, g2 = (None, None) if gen is None or p.gen is None else (float(gen[0]), float(gen[1]))
    r.__dict__.update(pmu_id=p.pmu_id, area=p.area, bus=p.bus, t=float(t), vm=abs(V), va=math.atan2(V.imag, V.real),
                      freq=float(freq), rocof=float(rocof), line_ids=p.line_ids, p=pp, q=qq, flags=int(flags),
                      **{GEN_KEYS[0]: g1, GEN_KEYS[1]: g2})
    return r


def default_idcodes(pmus: Iterable[PMUConfig]) -> dict[str, int]:
    """IDCODEs 1001, 1002, ... in placement order."""
    return {p.pmu_id: IDCODE_BASE + i for i, p in enumerate(pmus)}


def _phunit(full_scale: float) -> int:
    """PHUNIT factor (1e-5 units per bit) for a 16-bit range of ``full_scale``."""
    return max(1, min(0xFFFFFF, round(full_scale / 32767 / 1e-5)))


def station_for(p: PMUConfig, idcode: int, st: StreamSettings, cfgcnt: int = 0) -> c.StationConfig:
    lines = p.line_ids
    gen_i = p.gen is not None and GEN_OUTPUT
    names = ("V",) + tuple(f"I{lid}" for lid in lines) + (("IG",) if gen_i else ())
    units = ((False, _phunit(1.5 * st.v_base)),) + ((True, _phunit(30.0 * st.i_base)),) * (len(lines) + gen_i)
    an = ("SPEED", "ANGLE") if p.gen is not None and not GEN_OUTPUT else ()
    return c.StationConfig(name=p.pmu_id[:16], idcode=idcode, phasor_names=names, phasor_units=units,
                           analog_names=an, analog_units=((1, 1),) * len(an), polar=st.polar,
                           phasor_float=st.floats, analog_float=True, freq_float=st.floats and not st.int_freq,
                           fnom=int(st.f0), cfgcnt=cfgcnt)


class StreamEncoder:
    """Data and configuration frames of one stream of the given PMUs."""

    def __init__(self, pmus: Iterable[PMUConfig], idcodes: Mapping[str, int], settings: StreamSettings):
        self.pmus = list(pmus)
        self.st = settings
        missing = [p.pmu_id for p in self.pmus if p.pmu_id not in idcodes]
        if missing:
            raise ValueError(f"no IDCODE for PMUs {missing}")
        codes = [idcodes[p.pmu_id] for p in self.pmus]
        if len(set(codes)) != len(codes):
            raise ValueError("PMU IDCODEs must be distinct")
        self.idcodes = {p.pmu_id: idcodes[p.pmu_id] for p in self.pmus}
        stations = tuple(station_for(p, idcodes[p.pmu_id], settings) for p in self.pmus)
        self.cfg = c.ConfigFrame(settings.idcode, stations, settings.time_base, settings.rate, c.CFG2,
                                 version=settings.version)
        self._absent = {}
        nan = complex(math.nan, math.nan)
        for s in stations:
            self._absent[s.name] = (c.flags_to_stat(0, absent=True), (nan,) * len(s.phasor_names), math.nan,
                                    math.nan, (math.nan,) * len(s.analog_names), ())
        self._stat = [c.flags_to_stat(f, version=settings.version) for f in range(8)]
        self._stat_arr = np.array(self._stat, dtype=np.uint16)
        self._stat_absent = c.flags_to_stat(0, absent=True, version=settings.version)
        # array layout (wams.c37118.ArrayCodec): V first, then the lines' currents, per station
        ac = self.cfg.arrays
        self.ids = [p.pmu_id for p in self.pmus]
        self._n_lines = [len(p.lines) for p in self.pmus]
        self._v_idx = np.array(ac.ph_start[:-1], dtype=np.intp)
        self._cur_idx = np.array([ac.ph_start[i] + 1 + j for i, n in enumerate(self._n_lines) for j in range(n)],
                                 dtype=np.intp)
        self._cur_owner = np.array([i for i, n in enumerate(self._n_lines) for _ in range(n)], dtype=np.intp)
        self._ph_owner = np.repeat(np.arange(len(self.pmus)), np.diff(ac.ph_start))
        self._gen = [i for i, p in enumerate(self.pmus) if p.gen is not None]
        self._ig_idx = np.array([ac.ph_start[i] + 1 + self._n_lines[i] for i in self._gen] if GEN_OUTPUT else [],
                                dtype=np.intp)
        self._ig_owner = np.array(self._gen if GEN_OUTPUT else [], dtype=np.intp)
        self._nan_lines = [np.full(n, math.nan) for n in self._n_lines]

    def set_epoch(self, epoch: int) -> None:
        """Time stamps from now on are ``epoch`` + simulation time (the real-time plant sets the
        whole UTC second its clock started at)."""
        self.st = replace(self.st, epoch=int(epoch))

    def config_frame(self, kind: int = c.CFG2, t: float | None = None) -> bytes:
        soc, frac = self.split(t) if t is not None else (self.st.epoch, 0)
        return self.cfg.with_kind(kind, soc, frac).pack()

    def header_frame(self, text: str, t: float | None = None) -> bytes:
        soc, frac = self.split(t) if t is not None else (self.st.epoch, 0)
        return c.pack_header(self.st.idcode, text, soc, frac, version=self.st.version)

    def split(self, t: float) -> tuple[int, int]:
        """(SOC, FRACSEC) of simulation time t."""
        k = math.floor(t)
        soc, frac = c.split_time(t - k, self.st.time_base)
        return self.st.epoch + k + soc, frac

    def block(self, r) -> tuple:
        """One PMU block from a reading (``PMUReading`` or ``PMUFrame``), for ``data_frame_blocks``."""
        flags = int(r.flags)
        vm, va = r.vm, r.va
        V = complex(vm * math.cos(va), vm * math.sin(va))
        nan = complex(math.nan, math.nan)
        if flags & FLAG_INVALID:
            ph = [nan] * (1 + len(r.line_ids) + (GEN_OUTPUT and getattr(r, "gen_p", None) is not None))
        else:
            ph = [V * self.st.v_base]
            if r.line_ids:
                ib = self.st.i_base
                if V == 0 or not (math.isfinite(V.real) and math.isfinite(V.imag)):
                    ph += [nan] * len(r.line_ids)
                else:
                    ph += [(complex(p, q) / V).conjugate() * ib for p, q in zip(r.p.tolist(), r.q.tolist())]
        g1 = getattr(r, GEN_KEYS[0], None)
        an = ()
        if g1 is not None and GEN_OUTPUT:
            if not flags & FLAG_INVALID:
                ok = V != 0 and math.isfinite(V.real) and math.isfinite(V.imag)
                ph.append((complex(g1, r.gen_q) / V).conjugate() * self.st.i_base if ok else nan)
        elif g1 is not None:
            an = (float(g1), float(getattr(r, GEN_KEYS[1])))
        return (self._stat[flags & 7], ph, float(r.freq), float(r.rocof), an, ())

    def data_frame(self, t: float, readings: Iterable, time_unlocked: bool = False) -> bytes:
        """The data frame of instant ``t`` [s]: one block per PMU of the stream, absent ones
        marked so. ``readings``: those of instant t (others are ignored). Array operations over
        the PMUs (``data_frame_blocks`` is the per-block reference: the same bytes)."""
        by_id = {r.pmu_id: r for r in readings}
        rs = [by_id.get(pid) for pid in self.ids]
        nan = math.nan
        absent = np.array([r is None for r in rs])
        vm = np.array([nan if r is None else r.vm for r in rs])
        va = np.array([nan if r is None else r.va for r in rs])
        freq = np.array([nan if r is None else r.freq for r in rs], dtype=float)
        rocof = np.array([nan if r is None else r.rocof for r in rs], dtype=float)
        flags = np.array([0 if r is None else int(r.flags) for r in rs], dtype=np.intp)
        V = vm * np.exp(1j * va)
        ph = np.empty(self._ph_owner.size, dtype=complex)
        ph[self._v_idx] = V * self.st.v_base
        if self._cur_idx.size:
            P = np.concatenate([self._nan_lines[i] if r is None else r.p for i, r in enumerate(rs) if self._n_lines[i]])
            Q = np.concatenate([self._nan_lines[i] if r is None else r.q for i, r in enumerate(rs) if self._n_lines[i]])
            with np.errstate(all="ignore"):
                ph[self._cur_idx] = np.conj((P + 1j * Q) / V[self._cur_owner]) * self.st.i_base
        k1, k2 = GEN_KEYS
        g = [(nan, nan) if rs[i] is None or getattr(rs[i], k1, None) is None else (getattr(rs[i], k1), getattr(rs[i], k2))
             for i in self._gen]
        if GEN_OUTPUT:
            an = np.empty(0)
            if g:
                Sg = np.array([a + 1j * b for a, b in g])
                with np.errstate(all="ignore"):
                    ph[self._ig_idx] = np.conj(Sg / V[self._ig_owner]) * self.st.i_base
        else:
            an = np.array(g, dtype=float).reshape(-1)
        bad = absent | (flags & FLAG_INVALID).astype(bool)
        ph[bad[self._ph_owner]] = complex(nan, nan)
        stat = self._stat_arr[flags & 7]
        stat[absent] = self._stat_absent
        soc, frac = self.split(t)
        return self.cfg.arrays.pack(soc, frac, c.MSG_TQ_FAULT if time_unlocked else c.MSG_TQ_LOCKED, stat, ph,
                                    freq, rocof, an)

    def data_frame_blocks(self, t: float, readings: Iterable, time_unlocked: bool = False) -> bytes:
        """``data_frame`` block by block (``ConfigFrame.pack_data``): the reference."""
        by_id = {r.pmu_id: r for r in readings}
        blocks = [self.block(by_id[p.pmu_id]) if p.pmu_id in by_id else self._absent[p.pmu_id] for p in self.pmus]
        soc, frac = self.split(t)
        return self.cfg.pack_data(soc, frac, blocks, c.MSG_TQ_FAULT if time_unlocked else c.MSG_TQ_LOCKED)


@dataclass
class _Slot:
    pmu: PMUConfig
    v: int                 # index of the voltage phasor
    cur: list[int]         # index of the current phasor of each configured line
    speed: int | None
    angle: int | None
    line_ids: tuple[str, ...] = ()
    ig: int | None = None  # index of the unit's current phasor (generator PMUs, GEN_OUTPUT)


class StreamDecoder:
    """Readings of the run's PMUs from the data frames of one received configuration.

    A station maps to a PMU by its IDCODE (the run's table), else by its station name equal to a
    PMU id; unmapped stations are ignored (``unmapped``). Within a station, the voltage is the
    phasor named "V" (else the first voltage phasor), a line's current the one named "I<b>-<k>"
    (else the current phasors in the order of the PMU's lines). A station that cannot supply what
    its PMU measures raises ValueError (a configuration error, reported once)."""

    def __init__(self, cfg: c.ConfigFrame, pmus: Iterable[PMUConfig], idcodes: Mapping[str, int],
                 settings: StreamSettings):
        self.cfg = cfg
        self.st = settings
        by_id = {p.pmu_id: p for p in pmus}
        by_code = {code: by_id[pid] for pid, code in idcodes.items() if pid in by_id}
        self.slots: list[_Slot | None] = []
        self.unmapped: list[str] = []
        for s in cfg.stations:
            p = by_code.get(s.idcode) or by_id.get(s.name)
            if p is None:
                self.slots.append(None)
                self.unmapped.append(f"{s.name}/{s.idcode}")
                continue
            self.slots.append(self._slot(s, p))
        mapped = [s.pmu.pmu_id for s in self.slots if s is not None]
        if len(set(mapped)) != len(mapped):
            raise ValueError(f"stream {cfg.idcode}: two stations map to the same PMU ({sorted(mapped)})")
        self.pmu_ids = frozenset(mapped)
        self.last_t: dict[str, float] = {}
        self.cfg_change = False          # the last frame announced a configuration change (STAT bit 10)
        self.epoch = settings.epoch      # UNIX second of simulation time 0
        ac = cfg.arrays
        self._st_idx = np.array([i for i, sl in enumerate(self.slots) if sl is not None], dtype=np.intp)
        kept = [sl for sl in self.slots if sl is not None]
        self._kept = kept
        self._v_idx = np.array([ac.ph_start[i] + sl.v for i, sl in enumerate(self.slots) if sl is not None],
                               dtype=np.intp)
        self._cur_idx = np.array([ac.ph_start[i] + k for i, sl in enumerate(self.slots) if sl is not None
                                  for k in sl.cur], dtype=np.intp)
        self._cur_owner = np.array([j for j, sl in enumerate(kept) for _ in sl.cur], dtype=np.intp)
        self._cur_start = np.cumsum([0] + [len(sl.cur) for sl in kept])
        self._speed = [] if GEN_OUTPUT else [
            (j, ac.an_start[self._st_idx[j]] + sl.speed, ac.an_start[self._st_idx[j]] + sl.angle)
            for j, sl in enumerate(kept) if sl.speed is not None and sl.angle is not None]
        self._ig_j = np.array([j for j, sl in enumerate(kept) if sl.ig is not None], dtype=np.intp)
        self._ig_ph = np.array([ac.ph_start[self._st_idx[j]] + sl.ig for j, sl in enumerate(kept) if sl.ig is not None],
                               dtype=np.intp)
        self.counters = Counter()
        self._tb = cfg.time_base
        self._grid = cfg.data_rate if cfg.data_rate > 0 else None

    @staticmethod
    def _slot(s: c.StationConfig, p: PMUConfig) -> _Slot:
        names = list(s.phasor_names)
        volts = [i for i, (cur, _f) in enumerate(s.phasor_units) if not cur]
        currents = [i for i, (cur, _f) in enumerate(s.phasor_units) if cur]
        v = names.index("V") if "V" in names else (volts[0] if volts else None)
        if v is None:
            raise ValueError(f"station {s.name!r} (IDCODE {s.idcode}) has no voltage phasor for PMU {p.pmu_id}")
        cur = []
        for k, lid in enumerate(p.line_ids):
            nm = f"I{lid}"
            if nm in names:
                cur.append(names.index(nm))
            elif k < len(currents):
                cur.append(currents[k])
            else:
                raise ValueError(f"station {s.name!r} (IDCODE {s.idcode}) has no current phasor for line {lid} "
                                 f"of PMU {p.pmu_id}")
        an = list(s.analog_names)
        ig = None
        if p.gen is not None and GEN_OUTPUT:
            if "IG" in names:
                ig = names.index("IG")
            elif len(currents) > len(cur):
                ig = currents[len(cur)]                  # the first current phasor not of a line
            else:
                raise ValueError(f"station {s.name!r} (IDCODE {s.idcode}) has no current phasor for the unit "
                                 f"of PMU {p.pmu_id}")
        return _Slot(p, v, cur, an.index("SPEED") if "SPEED" in an else None,
                     an.index("ANGLE") if "ANGLE" in an else None, p.line_ids, ig)

    def time_of(self, head: c.FrameHead) -> float:
        """Simulation time [s] of a frame's time stamp (snapped to the reporting grid)."""
        t = (head.soc - self.epoch) + head.fracsec / self._tb
        if self._grid:
            k = round(t * self._grid)
            if abs(t - k / self._grid) <= 2.0 / self._tb:
                t = k / self._grid
        return t

    def decode(self, frame: bytes, head: c.FrameHead | None = None) -> tuple[float, list[PMUReading]]:
        """(time, readings) of one data frame; absent blocks (data error 10) give no reading, a
        reading not newer than the PMU's last one is dropped (``out_of_order``). Raises C37Error."""
        a = self.cfg.arrays.unpack(frame, head)
        t = self.time_of(a.head)
        kept = self._kept
        self.cfg_change = bool((a.stat & c.STAT_CFG_CHANGE).any())
        stat = a.stat[self._st_idx]
        flags = self.cfg.arrays.stat_table[stat].astype(np.intp)
        if a.head.message_time_quality == c.MSG_TQ_FAULT:
            flags |= FLAG_TIME_UNLOCKED
        absent = (stat & c.STAT_DATA_ERROR) == c.STAT_ERR_ABSENT
        V = a.phasors[self._v_idx] * (1.0 / self.st.v_base)
        vm, va = np.abs(V), np.angle(V)
        S = V[self._cur_owner] * np.conj(a.phasors[self._cur_idx] * (1.0 / self.st.i_base))
        freq, rocof = a.freq[self._st_idx], a.dfreq[self._st_idx]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(vm) & np.isfinite(va) & np.isfinite(freq) & (freq > 0) & np.isfinite(rocof)
        if S.size:
            bad_s = ~(np.isfinite(S.real) & np.isfinite(S.imag))
            if bad_s.any():
                ok &= np.bincount(self._cur_owner, weights=bad_s, minlength=len(kept)) == 0
        if self._ig_j.size:            # the units' output: S = V conj(I)
            Sg = V[self._ig_j] * np.conj(a.phasors[self._ig_ph] * (1.0 / self.st.i_base))
            ok[self._ig_j] &= np.isfinite(Sg.real) & np.isfinite(Sg.imag)
        invalid = (~ok | (flags & FLAG_INVALID).astype(bool)) & ~absent
        if invalid.any():             # placeholders, as the project sends an invalid reading
            flags[invalid] |= FLAG_INVALID
            vm[invalid] = va[invalid] = rocof[invalid] = 0.0
            freq[invalid] = self.st.f0
            S[invalid[self._cur_owner]] = 0.0
            self.counters["invalid"] += int(invalid.sum())
        P, Q = S.real.copy(), S.imag.copy()
        P.setflags(write=False)
        Q.setflags(write=False)
        gen = {}
        for j, i_s, i_a in self._speed:
            gs, ga = float(a.analogs[i_s]), float(a.analogs[i_a])
            if math.isfinite(gs) and gs >= 0 and math.isfinite(ga) and not invalid[j]:
                gen[j] = (gs, ga)
        if self._ig_j.size:
            Sg[invalid[self._ig_j]] = 0.0
            for j, z in zip(self._ig_j.tolist(), Sg.tolist()):
                gen[j] = (z.real, z.imag)
        n_abs = int(absent.sum())
        if n_abs:
            self.counters["absent"] += n_abs
        vm_l, va_l, f_l, r_l, fl_l = vm.tolist(), va.tolist(), freq.tolist(), rocof.tolist(), flags.tolist()
        k1, k2 = GEN_KEYS
        cs = self._cur_start
        new = object.__new__
        last = self.last_t
        out = []
        for j, slot in enumerate(kept):
            if absent[j]:
                continue
            pid = slot.pmu.pmu_id
            lt = last.get(pid)
            if lt is not None and t <= lt:
                self.counters["out_of_order"] += 1
                continue
            last[pid] = t
            p = slot.pmu
            g1, g2 = gen.get(j, (None, None))
            r = new(PMUReading)
            # the frozen dataclass filled directly, as wams.pmu does on its hot path
            r.__dict__.update(pmu_id=pid, area=p.area, bus=p.bus, t=t, vm=vm_l[j], va=va_l[j], freq=f_l[j],
                              rocof=r_l[j], line_ids=slot.line_ids, p=P[cs[j]:cs[j + 1]], q=Q[cs[j]:cs[j + 1]],
                              flags=fl_l[j], **{k1: g1, k2: g2})
            out.append(r)
        self.counters["frames"] += 1
        return t, out
