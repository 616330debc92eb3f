"""A controller's PMU readings gathered as arrays, and the reading rules of ``gridmpc.control``
applied to all of them at once.

Readings are anything with the attributes of a PMU frame (``wams.pmu.PMUReading`` in process,
``bus_schemas.PMUFrame`` over the bus); a reporting instant of the in-process plant
(``wams.pmubank.BankReadings``) is gathered by indexing its arrays, the rules evaluated once per
instant for every PMU, without building a reading per PMU. Both give the same arrays (the rules
are the arrays' in both), so what follows is computed alike on both paths.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plant.timing import TIME_TOL
from wams.pmubank import BankReadings

VM_MAX = 2.0          # pu: a voltage magnitude above this is bad data
S_MAX = 50.0          # pu (5 GW): a line flow above this is bad data

# why a reading cannot be used, by code (0: it can)
PROBLEMS = ("", "flagged", "stale", "future", "nonfinite", "range")
FLAGGED, STALE, FUTURE, NONFINITE, RANGE = 1, 2, 3, 4, 5
_NONE = ()            # the flows of a missing reading


@dataclass
class Gathered:
    """Readings of PMUs ``ids`` (one entry per id; ``present`` False where the set has none)."""

    present: np.ndarray     # bool
    base: np.ndarray        # code of the rules that do not depend on the instant (0: none applies)
    ts: np.ndarray          # time stamp [s] (NaN: none)
    V: np.ndarray           # voltage phasor vm exp(j va) [pu]
    freq: np.ndarray        # [Hz]
    gen_S: np.ndarray       # unit output gen_p + j gen_q [pu] (NaN where the PMU has no unit)
    line_S: np.ndarray      # the flow of the line asked for [pu] (NaN: not measured there)


def base_codes(flags, vm, va, flows_nonfinite, flows_over) -> np.ndarray:
    """The rules that do not depend on the instant, the first that applies: flagged; a non-finite
    value (``vm``, ``va``, a flow); out of range (``vm`` outside [0, VM_MAX] pu, a flow above
    S_MAX pu in p or q)."""
    code = np.zeros(np.shape(vm), np.int64)
    with np.errstate(invalid="ignore"):
        code[~((vm >= 0.0) & (vm <= VM_MAX)) | flows_over] = RANGE
        code[~(np.isfinite(vm) & np.isfinite(va)) | flows_nonfinite] = NONFINITE
    code[np.asarray(flags) != 0] = FLAGGED
    return code


def _flow_checks(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """(nonfinite, over) per PMU whose flows are p[lo:hi], q[lo:hi]."""
    with np.errstate(invalid="ignore"):
        bad = ~(np.isfinite(p) & np.isfinite(q))
        over = (np.abs(p) > S_MAX) | (np.abs(q) > S_MAX)
    cb = np.concatenate(([0], np.cumsum(bad)))
    co = np.concatenate(([0], np.cumsum(over)))
    return cb[hi] > cb[lo], co[hi] > co[lo]


def gather(frames, ids, lines=None, plan_cache: dict | None = None) -> Gathered:
    """The readings of ``ids`` in ``frames`` (a mapping PMU id -> reading); ``lines``: per id a
    line id whose flow to return in ``line_S`` (or None). ``plan_cache``: a dict the caller keeps,
    for the index plan of a bank's sets."""
    if isinstance(frames, BankReadings):
        return _gather_bank(frames, ids, lines, plan_cache if plan_cache is not None else {})
    n = len(ids)
    present = [False] * n
    flags = [0] * n
    ts, vm, va, freq = ([math.nan] * n for _ in range(4))
    gen_S, line_S = [complex(math.nan, math.nan)] * n, [complex(math.nan, math.nan)] * n
    P, Q = [], []
    for i, pid in enumerate(ids):
        f = frames.get(pid)
        if f is None:
            P.append(_NONE)
            Q.append(_NONE)
            continue
        present[i] = True
        flags[i] = getattr(f, "flags", 0) or 0
        t = getattr(f, "t_meas", getattr(f, "t", None))
        ts[i] = math.nan if t is None else t
        vm[i], va[i] = f.vm, f.va
        freq[i] = getattr(f, "freq", math.nan)
        if getattr(f, "gen_p", None) is not None:
            gen_S[i] = complex(f.gen_p, f.gen_q)
        P.append(f.p)
        Q.append(f.q)
        if lines is not None and lines[i] is not None:
            try:
                j = list(f.line_ids).index(lines[i])
            except ValueError:
                continue
            line_S[i] = complex(f.p[j], f.q[j])
    sizes = np.array([len(x) for x in P], int)
    hi = np.cumsum(sizes)
    p = np.concatenate([np.asarray(x, float) for x in P]) if n else np.zeros(0)
    q = np.concatenate([np.asarray(x, float) for x in Q]) if n else np.zeros(0)
    nf, ov = _flow_checks(p, q, hi - sizes, hi)
    present = np.array(present, bool)
    vm, va = np.array(vm, float), np.array(va, float)
    base = base_codes(np.array(flags, np.int64), vm, va, nf, ov)
    base[~present] = 0
    return Gathered(present=present, base=base, ts=np.array(ts, float), V=vm * np.exp(1j * va),
                    freq=np.array(freq, float), gen_S=np.array(gen_S, complex), line_S=np.array(line_S, complex))


def _frame_memo(fr: BankReadings) -> tuple:
    """Per reporting instant, for every PMU of the bank: base codes, phasors, flows, unit outputs
    (computed once, kept on the set)."""
    m = fr.memo
    if m is None:
        b = fr.bank
        nf, ov = _flow_checks(fr.p, fr.q, b.line_start, b.line_end)
        gen_S = np.full(b.n, np.nan + 0j)
        gen_S[b.gen_pmus] = fr.gen_p + 1j * fr.gen_q
        m = fr.memo = (base_codes(fr.flags, fr.vm, fr.va, nf, ov), fr.vm * np.exp(1j * fr.va),
                       fr.p + 1j * fr.q, gen_S)
    return m


def _gather_bank(fr: BankReadings, ids, lines, cache: dict) -> Gathered:
    bank = fr.bank
    key = (id(bank), tuple(ids), None if lines is None else tuple(lines))
    plan = cache.get(key)
    if plan is None or plan[0] is not bank:
        idx = np.array([bank.index.get(pid, -1) for pid in ids], int)
        pos = np.full(len(ids), -1, int)           # the asked line's flow in the set's flow arrays
        if lines is not None:
            for k, (i, lid) in enumerate(zip(idx, lines)):
                if i >= 0 and lid is not None and lid in bank.line_ids[i]:
                    pos[k] = bank.line_start[i] + bank.line_ids[i].index(lid)
        plan = cache[key] = (bank, idx, bool((idx >= 0).all()), pos, bool((pos >= 0).all()))
    _bank, idx, all_present, pos, all_lines = plan
    base, V, S, gS = _frame_memo(fr)
    n = len(ids)
    if all_present:
        present = np.ones(n, bool)
        g = Gathered(present=present, base=base[idx], ts=np.full(n, fr.t), V=V[idx], freq=fr.freq[idx],
                     gen_S=gS[idx], line_S=np.full(n, np.nan + 0j))
    else:
        present = idx >= 0
        ii = np.where(present, idx, 0)
        nan = np.nan + 0j
        g = Gathered(present=present, base=np.where(present, base[ii], 0), ts=np.where(present, fr.t, np.nan),
                     V=np.where(present, V[ii], nan), freq=np.where(present, fr.freq[ii], np.nan),
                     gen_S=np.where(present, gS[ii], nan), line_S=np.full(n, nan))
    if lines is not None:
        g.line_S = S[pos] if all_lines else np.where(pos >= 0, S[np.maximum(pos, 0)], np.nan + 0j)
    return g


def problems(g: Gathered, t: float | None) -> np.ndarray:
    """Code (``PROBLEMS``) of why each present reading cannot be used at instant ``t`` (0: it
    can; missing ones 0 too, see ``present``), the first that applies of: flagged; stamped at
    another time than ``t`` (stale if earlier, future if later); a non-finite value; out of range
    (:func:`base_codes`)."""
    code = g.base
    if t is None:
        return code
    off = np.abs(g.ts - t) > TIME_TOL          # NaN (no stamp): not off
    if not off.any():
        return code
    code = code.copy()
    late = off & (code != FLAGGED)
    code[late] = np.where(g.ts[late] < t, STALE, FUTURE)
    return code


def unit_range(g: Gathered) -> np.ndarray:
    """A unit's output missing or above S_MAX pu (NaN included): the unit's reading is out of range."""
    with np.errstate(invalid="ignore"):
        return ~((np.abs(g.gen_S.real) <= S_MAX) & (np.abs(g.gen_S.imag) <= S_MAX))
