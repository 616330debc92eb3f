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


_NO_FAULTS: dict = {}


class PMU:
    """Stateful PMU: frequency estimation, noise and faults; see the module docstring. The
    measurement itself is :class:`wams.pmubank.PMUBank`'s, as a bank of one; the faults are
    applied here."""

    def __init__(self, config: PMUConfig, f0: float = 60.0, noise_tve: float = 0.0, seed: int | None = None):
        from .pmubank import PMUBank

        if not isinstance(config, PMUConfig):
            raise ValueError(f"config must be a PMUConfig, got {type(config).__name__}")
        self._bank = PMUBank([config], f0=f0, noise_tve=noise_tve, seeds=[seed])
        self.config = config
        self.f0 = self._bank.f0
        self.noise_tve = self._bank.noise_tve
        self._n = len(config.lines)
        self._gen = config.gen is not None
        self._faults: dict[str, tuple[float, float, float | None]] = {}  # kind -> (start, until, value)
        self._last_good: PMUReading | None = None

    def reset(self) -> None:
        """Forget the estimation history (the next reading is a first reading); faults are kept."""
        self._bank.reset()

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
    def measure(self, t: float, V: complex, S_lines: Any = (), S_gen: complex | None = None) -> PMUReading | None:
        """Frame at true time ``t`` [s] from the bus voltage phasor ``V`` [pu], the complex flows
        ``S_lines`` [pu] of the configured lines (in config order) and, on a generator PMU, the unit's
        output ``S_gen`` [pu] (required there); None during a dropout."""
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t must be finite, got {t!r}")
        n = self._n
        S = np.asarray(S_lines, dtype=complex).reshape(-1) if n else None
        size = S.size if n else len(S_lines)
        if size != n:
            raise ValueError(f"PMU {self.config.pmu_id!r}: expected {n} line flows, got {size}")
        if self._gen and S_gen is None:
            raise ValueError(f"PMU {self.config.pmu_id!r}: a generator PMU needs the unit's output S_gen")
        faults = self.active_faults(t) if self._faults else _NO_FAULTS
        sigma = [math.hypot(self.noise_tve, faults.get("noise") or 0.0)] if faults else None
        r = self._bank.measure(t, [complex(V)], S, [complex(S_gen)] if self._gen else None, sigma=sigma).reading(0)
        if not faults:
            if r.valid:
                self._last_good = r
            return r
        vm, p, gp = r.vm, r.p, r.gen_p
        flags = 0
        t_out = t
        bias = faults.get("bias")
        if bias is not None:
            vm += bias
            if n:
                p = _readonly(p + bias)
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
        finite = (math.isfinite(vm) and math.isfinite(r.freq) and math.isfinite(r.rocof)
                  and bool(np.isfinite(p).all() and np.isfinite(r.q).all())
                  and (not self._gen or (math.isfinite(gp) and math.isfinite(r.gen_q))))
        if not finite:
            flags |= FLAG_INVALID
        r = replace(r, t=t_out, vm=vm, p=p, gen_p=gp, flags=flags)
        if not flags & FLAG_INVALID:
            self._last_good = r
        return r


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
