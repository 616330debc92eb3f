"""Measurement faults applied by the WAMS to what it carries: PMU frames and state snapshots.

A fault window is set for one PMU of an area, for all of them (``"*"``) or for the area's state
snapshot (``"STATE"``), and is active for measurement times ``start <= t_meas < until`` (seconds of
simulation time). A window of a kind replaces the previous one for the same target; a PMU-specific
window wins over ``"*"``. Frames and snapshots are frozen dataclasses (``bus_schemas`` messages);
the tampered copy is made with ``dataclasses.replace``, so it is validated like any message.

Effect on a PMU frame (flags as in ``wams.pmu`` and IEEE C37.118: the wire never carries NaN, so a
non-finite measurement travels as placeholders with the invalid flag):

============= ==================================================================================
dropout       not forwarded
freeze        the last good frame of that PMU again, stamped now, flagged stale (none yet: dropped)
noise         complex relative error of RMS ``value`` on the voltage phasor, every line flow and the
              unit output
bias          ``value`` [pu] added to ``vm`` (not below 0), to every ``p`` and to ``gen_p``
value         ``vm`` = |value|, every ``p`` and ``gen_p`` = value (bad data)
nan           placeholders (vm = va = p = q = gen_p = gen_q = 0), flagged invalid
timestamp     ``t_meas`` shifted by ``value`` [s] (not below 0), flagged clock-unlocked
============= ==================================================================================

On a state snapshot: dropout and nan drop it (the set then reports STATE missing), freeze repeats
the last good snapshot stamped now, noise adds absolute Gaussian noise of RMS ``value`` to every
state and output.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import replace

import numpy as np

from .pmu import FLAG_INVALID, FLAG_STALE, FLAG_TIME_UNLOCKED

KINDS = ("dropout", "freeze", "noise", "bias", "value", "nan", "timestamp")
STATE_KINDS = ("dropout", "freeze", "noise", "nan")
ALL = "*"
STATE = "STATE"
WINDOW_EPS = 1e-7   # s: fault windows start and end this much early


class MeasurementFaults:
    """Fault windows per (area, target) and their application; see the module docstring."""

    def __init__(self, seed: int = 0):
        self._win: dict[tuple[str, str], dict[str, tuple[float, float, float | None]]] = {}
        self._last_frame: dict[str, object] = {}
        self._last_state: dict[str, object] = {}
        self._rng = np.random.default_rng(seed)
        self.applied = Counter()    # "<kind>" -> frames/snapshots affected

    def set(self, area: str, target: str, kind: str, start: float, until: float, value: float | None = None) -> None:
        if kind not in KINDS:
            raise ValueError(f"unknown measurement fault {kind!r} (known: {', '.join(KINDS)})")
        if target == STATE and kind not in STATE_KINDS:
            raise ValueError(f"{kind} does not apply to a state snapshot")
        if not (math.isfinite(start) and math.isfinite(until) and until > start):
            raise ValueError(f"fault window [{start}, {until}) is empty or not finite")
        self._win.setdefault((area, target), {})[kind] = (float(start), float(until), value)

    def set_window(self, area: str, target: str, kind: str, t0: float, t1: float, value: float | None = None) -> None:
        """:meth:`set` for the fault of a command active from t0 to t1 [s]: the window is moved back by
        ``WINDOW_EPS`` so that it covers the PMU and control instants in [t0, t1) despite rounding of
        k * period."""
        self.set(area, target, kind, t0 - WINDOW_EPS, t1 - WINDOW_EPS, value)

    def has_windows(self, area: str) -> bool:
        """True if a fault window (active, future or not yet found expired) is set on the area."""
        return any(w for (a, _t), w in self._win.items() if a == area)

    def active(self, area: str, target: str, t: float) -> dict[str, float | None]:
        """Kinds in force for a target at measurement time t (kind -> value)."""
        out: dict[str, float | None] = {}
        keys = [(area, target)] if target == STATE else [(area, ALL), (area, target)]
        for key in keys:
            w = self._win.get(key)
            if not w:
                continue
            for kind, (start, until, value) in list(w.items()):
                if t >= until:
                    del w[kind]
                elif t >= start:
                    out[kind] = value
        return out

    # ------------------------------------------------------------------ frames
    def frame(self, f):
        """The frame as the WAMS forwards it (None = not forwarded)."""
        act = self.active(f.area, f.pmu_id, f.t_meas) if self._win else {}
        if not act:
            if not f.flags:
                self._last_frame[f.pmu_id] = f
            return f
        for k in act:
            self.applied[k] += 1
        if "dropout" in act:
            return None
        if "freeze" in act:
            last = self._last_frame.get(f.pmu_id)
            if last is None:
                return None
            return replace(last, sender=f.sender, seq=f.seq, t_meas=f.t_meas, t_send=f.t_send,
                           flags=last.flags | FLAG_STALE)
        vm, va, p, q, flags, t = f.vm, f.va, np.array(f.p, float), np.array(f.q, float), f.flags, f.t_meas
        gp, gq = f.gen_p, f.gen_q
        gen = gp is not None
        s = act.get("noise")
        if s:
            z = self._rng.standard_normal(2 + 2 * p.size + 2 * gen) * (s * math.sqrt(0.5))
            V = vm * complex(math.cos(va), math.sin(va)) * complex(1.0 + z[0], z[1])
            vm, va = abs(V), math.atan2(V.imag, V.real)
            S = (p + 1j * q) * (1.0 + z[2:2 + 2 * p.size:2] + 1j * z[3:3 + 2 * p.size:2])
            p, q = S.real, S.imag
            if gen:
                Sg = complex(gp, gq) * complex(1.0 + z[-2], z[-1])
                gp, gq = Sg.real, Sg.imag
        b = act.get("bias")
        if b is not None:
            vm = max(0.0, vm + b)
            p = p + b
            if gen:
                gp = gp + b
        v = act.get("value")
        if v is not None:
            vm = abs(v)
            p = np.full_like(p, v)
            if gen:
                gp = float(v)
        if "nan" in act:
            vm = va = 0.0
            p = np.zeros_like(p)
            q = np.zeros_like(q)
            if gen:
                gp = gq = 0.0
            flags |= FLAG_INVALID
        sh = act.get("timestamp")
        if sh is not None:
            t = max(0.0, t + sh)
            flags |= FLAG_TIME_UNLOCKED
        return replace(f, vm=vm, va=va, p=p, q=q, gen_p=gp, gen_q=gq, flags=flags, t_meas=t)

    # ------------------------------------------------------------------ state snapshots
    def state(self, s):
        """The snapshot as the WAMS forwards it (None = dropped)."""
        act = self.active(s.area, STATE, s.t_meas) if self._win else {}
        if not act:
            self._last_state[s.area] = s
            return s
        for k in act:
            self.applied[f"state_{k}"] += 1
        if "dropout" in act or "nan" in act:
            return None
        if "freeze" in act:
            last = self._last_state.get(s.area)
            if last is None:
                return None
            return replace(last, sender=s.sender, seq=s.seq, t_meas=s.t_meas, t_send=s.t_send)
        sd = act.get("noise") or 0.0
        x = s.x + sd * self._rng.standard_normal(s.x.shape)
        y = s.y + sd * self._rng.standard_normal(s.y.shape)
        return replace(s, x=x, y=y)
