"""Do-no-harm guard at each actuator, on the plant side (as fielded wide-area damping controllers
have one): it watches every supplementary input (exciter ``exc_G<n>``, TCSC ``tcsc_<id>``) and what
that input does at its unit, and takes the input out when it harms.

A unit *trips* when, for its input:

* **energy**: the oscillation energy at the unit grows while the input drives it. Over the last two
  windows of ``WINDOW_S`` seconds (sampled at the control instants), the variance of the unit's
  speed deviation [pu²] (exciters: their machine; the TCSC: the mean of its area's machines) rose
  by more than ``growth`` (3) times and is above ``ENERGY_FLOOR``, the input's RMS over the last window
  is above ``U_MIN`` [pu] and the input is coherent with the speed oscillation (the correlation of
  the input with the speed deviation and with its derivative, √(r₁² + r₂²), above ``COHERENCE``:
  the input and the swing share their frequency, whatever the phase), at ``PERSIST`` control
  instants in a row;
* **rate**: its commands change faster than ``rate_limit`` [pu/s] ``RATE_COUNT`` times within
  ``RATE_WINDOW_S`` seconds;
* **timing**: its area's commands arrive outside the expected timing (a command answering an instant
  off the control grid, or not after the last one answered) ``TIMING_COUNT`` times within
  ``RATE_WINDOW_S`` seconds.

A tripped input is ramped linearly to zero over ``RAMP_S`` and locked out (held at zero whatever
is commanded), and with it every other input of its area: the area's controller plans with all of
them, and a plan carried out in part can harm (in a real-time run with a few of one area's units
locked out the grid lost synchronism; the PSSs alone are the known-safe state). The area re-arms
after ``quiet_s`` seconds without a further violation at any of its units, or by
:meth:`ActuatorGuard.rearm` (an operator's command). Every trip and re-arm is a note (the plant
sends it as a Status note; the recorder lists it under ``guard_trips``). Times are simulation
seconds, inputs pu; all checks are vectorized over the inputs of an area.
"""
from __future__ import annotations

import math
import re
from collections import deque
from dataclasses import dataclass, field

import numpy as np

WINDOW_S = 2.0        # s: energy windows (about one period of the inter-area mode)
ENERGY_FLOOR = 1e-9   # pu^2: speed-deviation variance below which nothing is "growing" (RMS 3e-5 pu)
U_MIN = 0.02          # pu: input RMS below which the input drives nothing
COHERENCE = 0.7
PERSIST = 5           # control instants in a row the energy criterion must hold (0.5 s at 10 Hz)
RATE_COUNT = 2
TIMING_COUNT = 3
RATE_WINDOW_S = 3.0
RAMP_S = 0.5
NOTE_RE = re.compile(r"^guard: t=(?P<t>[-0-9.]+) (?P<area>\S+) (?P<input>\S+) (?P<what>tripped|re-armed): (?P<why>[^;]*)")


@dataclass
class _Area:
    names: list[str]
    unit: list[np.ndarray]              # per input: machine indices whose mean speed is its local signal
    f: np.ndarray                       # per input: factor applied to the command (1 armed, 0 out)
    tripped: np.ndarray
    t_trip: np.ndarray
    t_last_violation: np.ndarray
    rate_v: list[deque] = field(default_factory=list)
    timing_v: deque = field(default_factory=deque)
    u_prev: np.ndarray | None = None
    t_prev: float = -math.inf
    a_prev: float = -math.inf
    u_hist: deque = field(default_factory=deque)      # (t, u applied) at the control instants
    w_hist: deque = field(default_factory=deque)      # (t, local speed deviations)
    hits: np.ndarray | None = None                    # per input: instants in a row the energy criterion held


class ActuatorGuard:
    """The guards of every input of the areas of ``specs`` (``gridmpc.driver.ControllerPort``)."""

    def __init__(self, ps, specs, dt: float, rate_limit: float = 1.5, growth: float = 3.0, quiet_s: float = 10.0,
                 enabled: bool = True):
        self.dt, self.rate_limit, self.growth, self.quiet_s, self.enabled = dt, rate_limit, growth, quiet_s, enabled
        self.n_win = max(3, int(round(WINDOW_S / dt)))
        numbers = {int(n): m for m, n in enumerate(np.asarray(ps.mac.mac))}
        self.areas: dict[str, _Area] = {}
        for s in specs:
            unit = []
            for name in s.input_names:
                m = re.fullmatch(r"exc_G(\d+)", name)
                if m and int(m.group(1)) in numbers:
                    unit.append(np.array([numbers[int(m.group(1))]]))
                else:                          # a TCSC (or another device): its area's machines
                    unit.append(np.asarray(s.gen_index, int))
            n = len(s.input_names)
            self.areas[s.name] = _Area(names=list(s.input_names), unit=unit, f=np.ones(n), tripped=np.zeros(n, bool),
                                       t_trip=np.full(n, -math.inf), t_last_violation=np.full(n, -math.inf),
                                       rate_v=[deque() for _ in range(n)])
        self.notes: list[str] = []
        self.trips: list[dict] = []

    # ------------------------------------------------------------------ commands
    def admit(self, area: str, t: float, answers: float, u: np.ndarray) -> np.ndarray:
        """A command for ``area`` answering the instant ``answers``, applied from ``t``: record rate
        and timing violations (and trip), return what may be applied (locked-out inputs at zero,
        ramping ones scaled)."""
        a = self.areas[area]
        u = np.asarray(u, float)
        if not self.enabled:
            return u
        k = answers / self.dt
        if abs(k - round(k)) > 1e-6 or answers <= a.a_prev + 1e-9:   # off the grid, or not after the last
            a.timing_v.append(t)
            a.t_last_violation[:] = t
        if a.u_prev is not None:
            rate = np.abs(u - a.u_prev) / max(t - a.t_prev, self.dt)
            for i in np.flatnonzero(rate > self.rate_limit):
                a.rate_v[i].append(t)
                a.t_last_violation[i] = t
        a.u_prev, a.t_prev, a.a_prev = u.copy(), t, max(a.a_prev, answers)
        for i, q in enumerate(a.rate_v):
            while q and q[0] < t - RATE_WINDOW_S:
                q.popleft()
            if len(q) >= RATE_COUNT and not a.tripped[i]:
                self._trip(area, i, t, f"rate of change above {self.rate_limit:g} pu/s {len(q)} times in "
                                       f"{RATE_WINDOW_S:g} s")
        while a.timing_v and a.timing_v[0] < t - RATE_WINDOW_S:
            a.timing_v.popleft()
        if len(a.timing_v) >= TIMING_COUNT and not a.tripped.all():
            self._trip(area, int(np.flatnonzero(~a.tripped)[0]), t,
                       f"{len(a.timing_v)} commands outside the control period's timing in {RATE_WINDOW_S:g} s")
        return u * a.f

    def apply(self, area: str, u: np.ndarray) -> np.ndarray:
        """``u`` with the area's lock-outs and ramps applied."""
        return np.asarray(u, float) * self.areas[area].f if self.enabled else np.asarray(u, float)

    # ------------------------------------------------------------------ control instants
    def observe(self, t: float, omega: np.ndarray, applied: dict[str, np.ndarray]) -> list[str]:
        """At a control instant: the machines' speeds [pu] and every area's applied inputs. Checks the
        energy criterion, moves ramps and re-arms; returns the areas whose factors changed."""
        if not self.enabled:
            return []
        changed = []
        dev = np.asarray(omega, float) - 1.0
        for name, a in self.areas.items():
            f0 = a.f.copy()
            a.u_hist.append(np.asarray(applied[name], float).copy())
            a.w_hist.append(np.array([dev[idx].mean() for idx in a.unit]))
            while len(a.u_hist) > 2 * self.n_win:
                a.u_hist.popleft()
                a.w_hist.popleft()
            if len(a.w_hist) == 2 * self.n_win:
                self._energy(name, a, t)
            # ramps of tripped inputs, and re-arming after a quiet time
            ramp = np.clip(1.0 - (t - a.t_trip) / RAMP_S, 0.0, 1.0)
            a.f = np.where(a.tripped, np.minimum(a.f, ramp), a.f)
            if a.tripped.any() and t - max(a.t_trip.max(), a.t_last_violation.max()) >= self.quiet_s - 1e-9:
                self.rearm(name, None, t, f"quiet for {self.quiet_s:g} s")
            if not np.array_equal(f0, a.f):
                changed.append(name)
        return changed

    def _energy(self, name: str, a: _Area, t: float) -> None:
        w = np.array(a.w_hist)                 # (2n, inputs)
        u = np.array(a.u_hist)
        n = self.n_win
        old, new = w[:n] - w[:n].mean(axis=0), w[n:] - w[n:].mean(axis=0)
        e_old, e_new = (old ** 2).mean(axis=0), (new ** 2).mean(axis=0)
        un = u[n:] - u[n:].mean(axis=0)
        u_rms = np.sqrt((un ** 2).mean(axis=0))
        dn = np.gradient(new, axis=0)

        def corr(x, y):
            den = np.sqrt((x ** 2).sum(axis=0) * (y ** 2).sum(axis=0))
            return np.where(den > 0, (x * y).sum(axis=0) / np.where(den > 0, den, 1.0), 0.0)
        coh = np.sqrt(corr(un, new) ** 2 + corr(un, dn) ** 2)
        bad = (e_new > self.growth * e_old) & (e_new > ENERGY_FLOOR) & (u_rms > U_MIN) & (coh > COHERENCE)
        a.hits = np.where(bad, (a.hits if a.hits is not None else 0) + 1, 0)
        bad &= a.hits >= PERSIST
        for i in np.flatnonzero(bad):
            a.t_last_violation[i] = t
            if not a.tripped[i]:
                self._trip(name, i, t, f"oscillation energy at the unit x{e_new[i] / max(e_old[i], 1e-30):.1f} "
                                       f"in {WINDOW_S:g} s, driven by the input (RMS {u_rms[i]:.3f} pu, "
                                       f"coherence {coh[i]:.2f})")

    # ------------------------------------------------------------------ trips
    def _trip(self, area: str, i: int, t: float, why: str) -> None:
        a = self.areas[area]
        first = not a.tripped.any()
        a.tripped[i] = True
        a.t_trip[i] = t
        a.t_last_violation[i] = max(a.t_last_violation[i], t)
        self.trips.append({"t": t, "area": area, "input": a.names[i], "reason": why})
        self.notes.append(f"guard: t={t:.2f} {area} {a.names[i]} tripped: {why}; ramped out over {RAMP_S:g} s "
                          f"and locked out")
        if first:                 # the rest of the area goes with it (its controller plans with all)
            for j in np.flatnonzero(~a.tripped):
                a.tripped[j] = True
                a.t_trip[j] = t
                self.trips.append({"t": t, "area": area, "input": a.names[j], "reason": f"with {a.names[i]}"})
                self.notes.append(f"guard: t={t:.2f} {area} {a.names[j]} tripped: with {a.names[i]} (the area's "
                                  f"controller plans with every input of the area); ramped out and locked out")

    def rearm(self, area: str, name: str | None, t: float, why: str = "operator") -> bool:
        """Put an area's tripped inputs back in service (``name``: one of them, or None; False if
        nothing of the area is tripped)."""
        a = self.areas.get(area)
        if a is None or (name is not None and name not in a.names) or not a.tripped.any():
            return False
        for i in np.flatnonzero(a.tripped):
            a.tripped[i] = False
            a.f[i] = 1.0
            a.rate_v[i].clear()
            self.notes.append(f"guard: t={t:.2f} {area} {a.names[i]} re-armed: {why}")
        a.timing_v.clear()
        a.hits = None
        return True

    def counters(self) -> dict[str, int]:
        return {"guard_trips": len(self.trips),
                "guard_locked_out": int(sum(int(a.tripped.sum()) for a in self.areas.values()))}


def parse_note(note: str) -> dict | None:
    """A guard note back as {t, area, input, what, reason} (None if it is not one)."""
    m = NOTE_RE.match(note)
    if m is None:
        return None
    return {"t": float(m.group("t")), "area": m.group("area"), "input": m.group("input"), "what": m.group("what"),
            "reason": m.group("why") or ""}
