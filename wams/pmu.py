"""PMU frames computed from plant quantities, with seeded noise and measurement-fault hooks.

Units: voltage magnitude and line flows in per unit (100 MVA base), angles in radians relative to
the synchronously rotating reference at ``f0`` (as the plant's network solution), frequency in Hz,
ROCOF in Hz/s, time in seconds (the caller's clock: simulation time or a wall clock).

Frequency: backward difference of the measured phasor angle between consecutive readings,
``freq = f0 + wrap(va - va_prev) / (2 pi dt)`` with ``wrap`` into ``[-pi, pi)`` (so offsets up to
``1 / (2 dt)`` Hz are unambiguous). It is the mean frequency over the last interval (a lag of
``dt / 2``). ``rocof`` is the difference of successive estimates divided by the spacing of their
mid-points (``dt`` for uniform reporting). The first reading reports ``f0`` and ``rocof = 0``, the
second the first real estimate and ``rocof = 0``. A time stamp not after the previous one repeats the
previous estimates. Frequency is computed from the *noisy* phasor, so phasor noise propagates.

A generator PMU (``PMUConfig.gen`` set) also measures the unit's current phasor, reported as the
unit's output ``gen_p + j gen_q = V conj(I)`` [pu, system base] at its terminal (what a PMU computes
from its voltage and current phasors; no PMU measures rotor speed or angle).

Noise (seeded, ``numpy.random.default_rng(seed)``; every call draws ``2 + 2 * n_lines`` normals, two
more on a generator PMU, so the sequence does not depend on fault windows): the phasor gets a complex
Gaussian relative error of RMS ``noise_tve`` (RMS total vector error), each line flow and the unit's
output ``S = P + jQ`` a relative complex error of the same RMS. A "noise" fault adds an independent
error of RMS ``value``.

Faults (``set_fault(kind, until, value)``, active for true time ``start <= t < until``, then
forgotten; a new fault of a kind replaces the old one):

=========== ===========================================================================
dropout     ``measure`` returns None (internal estimation carries on)
freeze      returns the last good reading again (same values) with the new time stamp and
            ``FLAG_STALE``; None if there was no good reading yet
noise       extra noise of RMS ``value`` on the phasor and the flows
bias        ``value`` [pu] added to ``vm``, to every ``p`` and to ``gen_p``
nan         ``vm`` is NaN (``FLAG_INVALID``)
timestamp   the time stamp is ``t + value`` [s] (``FLAG_TIME_UNLOCKED``); estimation uses true t
=========== ===========================================================================

A reading is *good* when it is neither invalid nor stale. Any non-finite output value sets
``FLAG_INVALID``.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

FLAG_INVALID = 1
FLAG_STALE = 2
FLAG_TIME_UNLOCKED = 4

FAULT_KINDS = ("dropout", "freeze", "noise", "bias", "nan", "timestamp")
_VALUED = {"noise", "bias", "timestamp"}

TWO_PI = 2.0 * math.pi
_SQRT_HALF = math.sqrt(0.5)


def line_id(a: int, b: int) -> str:
    """Identifier of line a-b measured at bus a toward bus b."""
    return f"{a}-{b}"


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


@dataclass(frozen=True)
class PMUConfig:
    """Placement of one PMU: id, area, bus, measured lines ``(bus, other end)``, optional generator."""

    pmu_id: str
    area: str
    bus: int
    lines: tuple[tuple[int, int], ...] = ()
    gen: int | None = None

    def __post_init__(self) -> None:
        where = f"PMU {self.pmu_id!r}"
        if not isinstance(self.pmu_id, str) or not self.pmu_id:
            raise ValueError(f"pmu_id must be a non-empty string, got {self.pmu_id!r}")
        if not isinstance(self.area, str) or not self.area:
            raise ValueError(f"{where}: area must be a non-empty string, got {self.area!r}")
        if not _is_int(self.bus) or self.bus < 1:
            raise ValueError(f"{where}: bus must be a positive integer, got {self.bus!r}")
        object.__setattr__(self, "bus", int(self.bus))
        if self.gen is not None:
            if not _is_int(self.gen) or self.gen < 1:
                raise ValueError(f"{where}: gen must be a positive integer, got {self.gen!r}")
            object.__setattr__(self, "gen", int(self.gen))
        lines = []
        for ln in self.lines:
            if isinstance(ln, (str, bytes)) or not isinstance(ln, Iterable):
                raise ValueError(f"{where}: line {ln!r} must be a pair [bus, other bus]")
            ln = tuple(ln)
            if len(ln) != 2 or not all(_is_int(x) for x in ln):
                raise ValueError(f"{where}: line {ln!r} must be a pair of integer bus numbers")
            a, b = int(ln[0]), int(ln[1])
            if a != self.bus:
                raise ValueError(f"{where}: line {a}-{b} does not start at the PMU's bus {self.bus}")
            if b < 1 or b == a:
                raise ValueError(f"{where}: line {a}-{b} has a bad far-end bus {b}")
            if (a, b) in lines:
                raise ValueError(f"{where}: line {a}-{b} listed twice")
            lines.append((a, b))
        object.__setattr__(self, "lines", tuple(lines))

    @property
    def line_ids(self) -> tuple[str, ...]:
        return tuple(line_id(a, b) for a, b in self.lines)


@dataclass(frozen=True)
class PMUReading:
    """One PMU frame. ``p``, ``q`` [pu] are read-only arrays in the order of ``line_ids``;
    ``gen_p``, ``gen_q`` [pu, system base]: the unit's output at its terminal (generator PMUs only,
    else None)."""

    pmu_id: str
    area: str
    bus: int
    t: float
    vm: float
    va: float
    freq: float
    rocof: float
    line_ids: tuple[str, ...]
    p: np.ndarray
    q: np.ndarray
    gen_p: float | None = None
    gen_q: float | None = None
    flags: int = 0

    @property
    def valid(self) -> bool:
        return not self.flags & FLAG_INVALID

    @property
    def stale(self) -> bool:
        return bool(self.flags & FLAG_STALE)

    @property
    def phasor(self) -> complex:
        return complex(self.vm * math.cos(self.va), self.vm * math.sin(self.va))


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


_EMPTY = _readonly(np.zeros(0))          # p, q of a PMU without lines (shared, read-only)
_NO_FAULTS: dict = {}


class PMU:
    """Stateful PMU: frequency estimation, noise and faults; see the module docstring."""

    def __init__(self, config: PMUConfig, f0: float = 60.0, noise_tve: float = 0.0, seed: int | None = None):
        if not isinstance(config, PMUConfig):
            raise ValueError(f"config must be a PMUConfig, got {type(config).__name__}")
        f0, noise_tve = float(f0), float(noise_tve)
        if not (math.isfinite(f0) and f0 > 0):
            raise ValueError(f"f0 must be finite and > 0, got {f0!r}")
        if not (math.isfinite(noise_tve) and noise_tve >= 0):
            raise ValueError(f"noise_tve must be finite and >= 0, got {noise_tve!r}")
        self.config = config
        self.f0 = f0
        self.noise_tve = noise_tve
        self._rng = np.random.default_rng(seed)
        self._n = len(config.lines)
        self._gen = config.gen is not None
        self._line_ids = config.line_ids
        self._faults: dict[str, tuple[float, float, float | None]] = {}  # kind -> (start, until, value)
        self._last_good: PMUReading | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the estimation history (the next reading is a first reading); faults are kept."""
        self._t_prev: float | None = None
        self._va_prev = 0.0
        self._dt_prev = 0.0
        self._f_est: float | None = None  # last angle-based estimate
        self._freq = self.f0
        self._rocof = 0.0

    # ---- faults --------------------------------------------------------------------------------
    def set_fault(self, kind: str, until: float, value: float | None = None, *, start: float = -math.inf) -> None:
        """Activate a measurement fault for true time ``start <= t < until``; ``value`` is needed by
        "noise" (RMS, >= 0), "bias" [pu] and "timestamp" [s] and ignored by the others."""
        if kind not in FAULT_KINDS:
            raise ValueError(f"unknown fault kind {kind!r}; expected one of {FAULT_KINDS}")
        until, start = float(until), float(start)
        if math.isnan(until) or math.isnan(start):
            raise ValueError("fault start/until must be numbers")
        if kind in _VALUED:
            if value is None or not math.isfinite(float(value)):
                raise ValueError(f"fault {kind!r} needs a finite value, got {value!r}")
            value = float(value)
            if kind == "noise" and value < 0:
                raise ValueError(f"noise fault value must be >= 0, got {value!r}")
        else:
            value = None
        self._faults[kind] = (start, until, value)

    def clear_faults(self, kind: str | None = None) -> None:
        """Remove one fault kind, or all."""
        if kind is None:
            self._faults.clear()
        else:
            self._faults.pop(kind, None)

    def active_faults(self, t: float) -> dict[str, float | None]:
        """Faults in force at true time ``t`` (kind -> value); expired ones are forgotten."""
        out = {}
        for kind, (start, until, value) in list(self._faults.items()):
            if t >= until:
                del self._faults[kind]
            elif t >= start:
                out[kind] = value
        return out

    # ---- measurement ---------------------------------------------------------------------------
    def _estimate(self, t: float, va: float) -> tuple[float, float]:
        if self._t_prev is None:
            self._t_prev, self._va_prev = t, va
            self._freq, self._rocof = self.f0, 0.0
            return self._freq, self._rocof
        dt = t - self._t_prev
        if dt <= 0:
            return self._freq, self._rocof
        d = (va - self._va_prev + math.pi) % TWO_PI - math.pi
        f = self.f0 + d / (TWO_PI * dt)
        rocof = 0.0 if self._f_est is None else (f - self._f_est) / (0.5 * (dt + self._dt_prev))
        self._t_prev, self._va_prev, self._dt_prev, self._f_est = t, va, dt, f
        self._freq, self._rocof = f, rocof
        return f, rocof

    def measure(self, t: float, V: complex, S_lines: Any = (), S_gen: complex | None = None) -> PMUReading | None:
        """Frame at true time ``t`` [s] from the bus voltage phasor ``V`` [pu], the complex flows
        ``S_lines`` [pu] of the configured lines (in config order) and, on a generator PMU, the unit's
        output ``S_gen`` [pu] (required there); None during a dropout."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        n = self._n
        if n:
            S = np.asarray(S_lines, dtype=complex).reshape(-1)
            size = S.size
        else:
            S, size = None, len(S_lines)
        if size != n:
            raise ValueError(f"PMU {self.config.pmu_id!r}: expected {n} line flows, got {size}")
        if self._gen:
            if S_gen is None:
                raise ValueError(f"PMU {self.config.pmu_id!r}: a generator PMU needs the unit's output S_gen")
            Sg = complex(S_gen)
        faults = self.active_faults(t) if self._faults else _NO_FAULTS

        z = self._rng.standard_normal(2 + 2 * n + 2 * self._gen)  # always drawn: stream independent of faults
        sigma = math.hypot(self.noise_tve, faults.get("noise") or 0.0) if faults else self.noise_tve
        V = complex(V)
        if sigma > 0:
            s = sigma * _SQRT_HALF
            V *= complex(1.0 + s * z[0], s * z[1])
            if n:
                S = S * (1.0 + s * (z[2:2 + 2 * n:2] + 1j * z[3:3 + 2 * n:2]))
            if self._gen:
                Sg *= complex(1.0 + s * z[-2], s * z[-1])
        vm, va = abs(V), math.atan2(V.imag, V.real)
        if math.isfinite(V.real) and math.isfinite(V.imag):
            freq, rocof = self._estimate(t, va)
        else:
            vm = va = freq = rocof = math.nan
        if n:
            p, q = S.real.copy(), S.imag.copy()
        else:
            p = q = _EMPTY
        gp, gq = (Sg.real, Sg.imag) if self._gen else (None, None)

        flags = 0
        t_out = t
        if faults:
            bias = faults.get("bias")
            if bias is not None:
                vm += bias
                if n:
                    p += bias
                if self._gen:
                    gp += bias
            if "nan" in faults:
                vm = math.nan
            shift = faults.get("timestamp")
            if shift is not None:
                t_out = t + shift
                flags |= FLAG_TIME_UNLOCKED
            if "dropout" in faults:
                return None
            if "freeze" in faults:
                last = self._last_good
                if last is None:
                    return None
                return replace(last, t=t_out, flags=last.flags & ~FLAG_TIME_UNLOCKED | FLAG_STALE | flags)

        finite = math.isfinite(vm) and math.isfinite(freq) and math.isfinite(rocof)
        if finite and n and not math.isfinite(float(np.add.reduce(p)) + float(np.add.reduce(q))):
            finite = bool(np.isfinite(p).all() and np.isfinite(q).all())   # an overflowing sum is no proof
        if finite and self._gen and not (math.isfinite(gp) and math.isfinite(gq)):
            finite = False
        if not finite:
            flags |= FLAG_INVALID
        if n:
            p.setflags(write=False)
            q.setflags(write=False)
        cfg = self.config
        # the frozen dataclass filled directly (its __init__ only assigns: 3x faster on this hot path)
        reading = object.__new__(PMUReading)
        reading.__dict__.update(pmu_id=cfg.pmu_id, area=cfg.area, bus=cfg.bus, t=t_out, vm=vm, va=va, freq=freq,
                                rocof=rocof, line_ids=self._line_ids, p=p, q=q, gen_p=gp, gen_q=gq,
                                flags=flags)
        if not flags & FLAG_INVALID:
            self._last_good = reading
        return reading


# ---- placement -----------------------------------------------------------------------------------
_KEYS = {"id", "area", "bus", "lines", "gen"}


def placement_from_dict(d: Any, *, buses: Iterable[int] | None = None, gens: Iterable[int] | None = None,
                        areas: Iterable[str] | None = None) -> list[PMUConfig]:
    """PMU placement from plain data, e.g. a TOML ``[[pmu]]`` array: a list of tables
    ``{id, area, bus, lines=[[bus, other], ...], gen}`` or a mapping with such a list under ``"pmu"``.
    Optional ``buses``, ``gens`` and ``areas`` restrict the allowed bus numbers (also line far
    ends), generator numbers and area names. Raises ValueError naming the bad entry."""
    if isinstance(d, Mapping):
        if set(d) != {"pmu"}:
            raise ValueError(f"placement mapping must have exactly the key 'pmu', got {sorted(d)}")
        d = d["pmu"]
    if isinstance(d, (str, bytes)) or not isinstance(d, Iterable):
        raise ValueError("placement must be a list of PMU entries")
    bus_set = None if buses is None else {int(b) for b in buses}
    gen_set = None if gens is None else {int(g) for g in gens}
    area_set = None if areas is None else set(areas)
    out: list[PMUConfig] = []
    seen: set[str] = set()
    for i, e in enumerate(d):
        if not isinstance(e, Mapping):
            raise ValueError(f"PMU entry {i}: must be a table, got {e!r}")
        where = f"PMU entry {i} ({e.get('id', '?')!r})"
        unknown = set(e) - _KEYS
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}; allowed {sorted(_KEYS)}")
        for key in ("id", "area", "bus"):
            if key not in e:
                raise ValueError(f"{where}: missing key {key!r}")
        lines = e.get("lines", ())
        if isinstance(lines, (str, bytes)) or not isinstance(lines, Iterable):
            raise ValueError(f"{where}: lines must be a list of [bus, other bus] pairs")
        try:
            cfg = PMUConfig(e["id"], e["area"], e["bus"], tuple(lines), e.get("gen"))
        except ValueError as exc:
            raise ValueError(f"{where}: {exc}") from None
        if cfg.pmu_id in seen:
            raise ValueError(f"{where}: duplicate id {cfg.pmu_id!r}")
        seen.add(cfg.pmu_id)
        if bus_set is not None:
            for b in (cfg.bus, *(b for _, b in cfg.lines)):
                if b not in bus_set:
                    raise ValueError(f"{where}: unknown bus {b}")
        if gen_set is not None and cfg.gen is not None and cfg.gen not in gen_set:
            raise ValueError(f"{where}: unknown generator {cfg.gen}")
        if area_set is not None and cfg.area not in area_set:
            raise ValueError(f"{where}: unknown area {cfg.area!r}")
        out.append(cfg)
    return out
