"""``gridmpc dashboard``: the live operator view of a distributed run, a web page on 127.0.0.1.

The dashboard is one more subscriber on the run's bus (Trace rows, controllers' commands and
statuses, faults and their answers, liveliness): it publishes nothing, declares no liveliness
token, and nobody waits for it, so the control loop cannot notice it. A thread receives from the
bus into :class:`LiveView` (bounded buffers); a Starlette app served by uvicorn sends the page, the
plotting library (plotly's ``plotly.min.js``, served from the installed plotly package) and, over
a websocket, a JSON snapshot of the view ``rate`` times a second (5 by default). ``/api/state``
gives the same snapshot once.

What it shows: the tie-line flows and the areas' centre-of-inertia angle differences as strip
charts, the areas' centre-of-inertia speeds and their spread, the mode meter on the tie flows, the
angle differences and the bus frequencies the PMUs measure (the WAMS's MeasurementSets, ``f_<bus>``
[Hz]): :func:`wams.modemeter.ringdown` over the last ``MODE_WINDOW`` s once a second, with its
valid inter-area modes, the shape of the least-damped one over the buses' frequencies, and an
alarm when one is damped less than ``threshold`` (5 % by default), and
:func:`wams.modemeter.ambient` over the last ``AMBIENT_S`` s every ``AMBIENT_EVERY`` s once it has
``AMBIENT_SPAN`` x ``AMBIENT_LAGS_S`` s of data (it assumes random excitation: small load
changes; a ringdown in its window weighs in too), each
controller's state -- ok (MPC), predicting (bridging missing data), fallback (zero input), silent
(no command for ``SILENT_S`` sim seconds), lost (its liveliness token gone without a "stopped"
status, or nothing heard from it -- no command, no status heartbeat -- for ``LOST_SIM_S`` of sim
time and ``LOST_WALL_S`` of wall time; it stays lost after the run's end) or stopped -- with its QP time,
the age of the data its last command answered, and its estimator counters when it reports any
(``est_*``), and the injected faults, plant events and process notes on a timeline.
"""
from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from bus_schemas import FLAG_INVALID, FLAG_STALE
from wams.modemeter import AMBIENT_SPAN, VALID, ambient, ringdown

from .listener import Listener
from ..measured_modes import BAND, flow_columns

STRIP_S = 30.0        # s of sim time kept in the strip charts
STRIP_DT = 0.1        # s between strip-chart points
METER_DT = 0.02       # s between the mode meter's samples (the PMU rate)
MODE_WINDOW = 10.0    # s: the mode meter's window
MODE_EVERY = 1.0      # wall s between two mode-meter runs
SILENT_S = 0.5        # sim s without a command: the controller is silent
LOST_SIM_S = 2.0      # sim s and ...
LOST_WALL_S = 5.0     # ... wall s without a command or a status (heartbeat, 1 a second): it is lost
MAX_NOTES = 200
THRESHOLD = 0.05
MAX_FLOWS = 8         # line flows shown (the ties first, then the case's other monitored lines)
MAX_FREQS = 64        # bus-frequency channels kept (the first PMU buses seen)
AMBIENT_S = 300.0     # s: the ambient estimate's window
AMBIENT_LAGS_S = 5.0  # s of correlation lags (the window needs AMBIENT_SPAN times this)
AMBIENT_EVERY = 10.0  # wall s between two ambient estimates
DRAIN_S = 0.05        # wall s the bus thread takes messages before it looks at the liveliness tokens
FREQ_COVER = 0.8      # a bus-frequency channel enters a window with frames for this share of it


def _weights(names: list[str]) -> np.ndarray:
    """The mode meter's channel weights: the bus frequencies together weigh as one flow or angle
    (dozens of them, each with its local swings and its share of the common frequency's drift,
    otherwise swamp the ties in the fit)."""
    n_f = sum(n.startswith("f_") for n in names)
    return np.array([1.0 / math.sqrt(n_f) if n.startswith("f_") else 1.0 for n in names])


class LiveView(Listener):
    """What the page shows, fed by :meth:`on_message` (bus thread), read by :meth:`snapshot`."""

    HANDLERS = {"trace": "on_trace", "ctrl": "on_ctrl", "status": "on_status", "fault": "on_fault",
                "fault_ack": "on_ack", "pdc": "on_pdc"}

    def __init__(self, ps=None, areas=None, scenario=None, controllers=(), threshold: float = THRESHOLD,
                 clock=time.monotonic):
        self.lock = threading.Lock()
        self.clock = clock                    # wall clock [s] of the heartbeat ages
        self.ps, self.areas, self.scenario = ps, areas, scenario
        self.threshold = float(threshold)
        self.controllers = list(controllers)
        self.cols: list[str] | None = None
        self.signals: list[str] = []          # tie flows and angle differences, in chart order
        self.speed_names: list[str] = []      # area centre-of-inertia speeds
        self.strip: deque = deque()           # rows [t, signals..., speeds..., spread]
        self.meter: deque = deque()           # rows [t, signals...] at METER_DT, AMBIENT_S long
        self.freq: deque = deque()            # rows [t, f of each bus in freq_buses (nan: none)]
        self._freq_at: dict[float, np.ndarray] = {}   # the recent rows by time stamp
        self.freq_buses: list[int] = []       # bus of each frequency column
        self.freq_area: dict[int, str] = {}   # area of each of those buses
        self._fcol: dict[int, int] = {}       # bus -> its column in the rows
        self.t = 0.0                          # latest plant time seen [s]
        self.t_strip = -math.inf
        self.t_meter = -math.inf
        self.ctrl: dict[str, dict] = {c: self._new_ctrl() for c in self.controllers}
        self.status: dict[str, dict] = {}
        self.faults: dict[str, dict] = {}
        self.notes: deque = deque(maxlen=MAX_NOTES)
        self.modes: list[dict] = []
        self.shape: dict = {}                 # the least-damped valid mode over the bus frequencies
        self.ambient_modes: list[dict] = []
        self.ambient_note = f"needs {AMBIENT_SPAN * AMBIENT_LAGS_S:g} s of data"
        self.mode_history: deque = deque(maxlen=600)   # (t, freq, damping) of the least damped valid mode
        self.mode_note = "waiting for data"
        self.stopped = False
        self.t_stop_wall: float | None = None  # wall clock when the plant said "stopped"
        self.alive: set[str] = set()          # processes with a liveliness token (Feeder)
        self.alive_known = False              # False until the Feeder has looked
        self.ever_alive: set[str] = set()     # processes whose token has been seen
        self.gone: dict[str, tuple] = {}      # process -> (sim t, run stopped?) when its token went
        self.counts = {"trace": 0, "rows": 0, "ctrl": 0, "status": 0, "fault": 0, "pdc": 0}
        self.viewers = 0                      # pages connected to the websocket now
        self._plan = None

    @staticmethod
    def _new_ctrl() -> dict:
        return {"mode": None, "t_cmd": None, "state": None, "heard_t": None, "heard_wall": None}

    def _heard(self, c: dict, t: float) -> None:
        """A command or a status of controller entry ``c`` at sim time ``t`` (under the lock)."""
        c["heard_t"] = t if c["heard_t"] is None else max(c["heard_t"], t)
        c["heard_wall"] = self.clock()

    def viewer(self, delta: int) -> None:
        """A page connected (+1) to the websocket or left it (-1)."""
        with self.lock:
            self.viewers += delta

    def set_alive(self, alive) -> None:
        """The processes holding a liveliness token now (from the bus)."""
        with self.lock:
            self.alive = set(alive)
            self.alive_known = True
            for name in self.alive:
                self.ever_alive.add(name)
                self.gone.pop(name, None)
            for name in self.ever_alive - self.alive:
                self.gone.setdefault(name, (self.t, self.stopped))

    # ------------------------------------------------------------------ bus side
    def _make_plan(self, cols: list[str]) -> None:
        """Column indices of the shown signals: ties, COI angle differences, COI speeds."""
        idx = {c: i for i, c in enumerate(cols)}
        ties = flow_columns(idx)[:MAX_FLOWS]
        gens = [int(c[7:]) for c in cols if c.startswith("omega_G")]
        M = (self.ps.mac.H / self.ps.mac.s) if self.ps is not None else np.ones(len(gens))
        num = [int(g) for g in self.ps.gen_numbers] if self.ps is not None else gens
        groups = ({a.name: [g for g in a.generators if g in gens] for a in self.areas.areas}
                  if self.areas is not None else {"all": gens})
        groups = {k: v for k, v in groups.items() if v}
        w = {a: (np.array([idx[f"omega_G{g}"] for g in gs]), np.array([idx[f"delta_G{g}"] for g in gs]),
                 M[[num.index(g) for g in gs]] / M[[num.index(g) for g in gs]].sum()) for a, gs in groups.items()}
        pairs = []
        if self.areas is not None:
            for a in self.areas.areas:
                for b in a.neighbours:
                    p = tuple(sorted((a.name, b)))
                    if p not in pairs and p[0] in w and p[1] in w:
                        pairs.append(p)
        self._plan = {"ties": [idx[c] for c in ties], "w": w, "pairs": pairs,
                      "omega": np.array([idx[f"omega_G{g}"] for g in gens])}
        self.signals = ties + [f"dtheta_{a}_{b}" for a, b in pairs]
        self.speed_names = [f"omega_coi_{a}" for a in w]

    def on_trace(self, tr) -> None:
        rows = tr.rows
        with self.lock:
            if self.cols is None:
                self.cols = list(tr.columns)
                self._make_plan(self.cols)
            elif list(tr.columns) != self.cols:
                return
            self.counts["trace"] += 1
            self.counts["rows"] += rows.shape[0]
            p = self._plan
            t = rows[:, 0]
            keep = t > self.t + 1e-12
            if not keep.any():
                return
            rows, t = rows[keep], t[keep]
            coi_w = {a: rows[:, wi] @ ww for a, (wi, _di, ww) in p["w"].items()}
            coi_d = {a: rows[:, di] @ ww for a, (_wi, di, ww) in p["w"].items()}
            sig = np.column_stack([rows[:, p["ties"]]] + [(coi_d[a] - coi_d[b])[:, None] for a, b in p["pairs"]]) \
                if (p["ties"] or p["pairs"]) else np.zeros((t.size, 0))
            om = rows[:, p["omega"]]
            spread = om.max(axis=1) - om.min(axis=1)
            spd = np.column_stack([coi_w[a] for a in p["w"]]) if p["w"] else np.zeros((t.size, 0))
            for k in range(t.size):       # pick samples at the two rates (a few per Trace)
                if t[k] >= self.t_meter + METER_DT - 1e-9:
                    self.meter.append(np.r_[t[k], sig[k]])
                    self.t_meter = t[k]
                if t[k] >= self.t_strip + STRIP_DT - 1e-9:
                    self.strip.append(np.r_[t[k], sig[k], spd[k], spread[k]])
                    self.t_strip = t[k]
            self.t = float(t[-1])
            while self.strip and self.strip[0][0] < self.t - STRIP_S:
                self.strip.popleft()
            while self.meter and self.meter[0][0] < self.t - AMBIENT_S - 1.0:
                self.meter.popleft()

    def on_pdc(self, ms) -> None:
        """A MeasurementSet (one area, one instant): its frames' bus frequencies [Hz] (not the
        invalid or stale ones) into the row of that instant."""
        with self.lock:
            self.counts["pdc"] += 1
            t = round(float(ms.t_meas), 6)
            row = self._freq_at.get(t)
            if row is None:
                if self.freq and t < self.freq[-1][0] - 1.0:
                    return                   # older than the rows still being filled
                row = np.full(1 + MAX_FREQS, np.nan)
                row[0] = t
                self._freq_at[t] = row
                self.freq.append(row)
                for old in [k for k in self._freq_at if k < t - 1.0]:
                    del self._freq_at[old]
                while self.freq and self.freq[0][0] < t - AMBIENT_S - 1.0:
                    self.freq.popleft()
            for f in ms.frames:
                if f.flags & (FLAG_INVALID | FLAG_STALE):
                    continue
                col = self._fcol.get(f.bus)
                if col is None:
                    if len(self.freq_buses) >= MAX_FREQS:
                        continue
                    col = self._fcol[f.bus] = 1 + len(self.freq_buses)
                    self.freq_buses.append(f.bus)
                    self.freq_area[f.bus] = ms.area
                row[col] = f.freq

    def on_ctrl(self, cmd) -> None:
        with self.lock:
            self.counts["ctrl"] += 1
            c = self.ctrl.setdefault(cmd.area, self._new_ctrl())
            self._heard(c, float(cmd.t_meas))
            if c["t_cmd"] is None or cmd.t_meas >= c["t_cmd"]:
                c.update(mode=cmd.mode, t_cmd=float(cmd.t_meas), answers=float(cmd.answers))

    def on_status(self, st) -> None:
        with self.lock:
            self.counts["status"] += 1
            self.status[st.process] = {"state": st.state, "t": st.t_meas, **st.counters}
            if st.process in self.ctrl:
                self.ctrl[st.process]["state"] = st.state
                self._heard(self.ctrl[st.process], float(st.t_meas))
            if st.process == "plant" and st.state == "stopped" and not self.stopped:
                self.stopped = True
                self.t_stop_wall = self.clock()
            if st.note:
                self.notes.append({"t": float(st.t_meas), "process": st.process, "state": st.state, "note": st.note})

    def on_fault(self, f) -> None:
        with self.lock:
            self.counts["fault"] += 1
            e = self.faults.setdefault(f.fault_id, {"id": f.fault_id, "acks": []})
            e.update(kind=f.kind, params={k: v if isinstance(v, (int, float, str, bool)) else list(v)
                                          for k, v in f.params.items()}, t_apply=f.t_apply)

    def on_ack(self, a) -> None:
        with self.lock:
            e = self.faults.setdefault(a.fault_id, {"id": a.fault_id, "acks": []})
            e["acks"].append({"by": a.sender, "accepted": a.accepted, "reason": a.reason, "t": a.t_meas})
            if e.get("t_apply") is None and a.accepted:
                e["t_apply"] = a.t_meas

    # ------------------------------------------------------------------ mode meter
    def meter_data(self, t_from: float) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """(t, Y, channels) from ``t_from`` on: the shown signals at METER_DT and every bus
        frequency with frames over FREQ_COVER of that span, interpolated onto the same times
        (over the span both have). Copies under the lock; call from a worker thread."""
        with self.lock:
            rows = []
            for r in reversed(self.meter):
                if r[0] < t_from:
                    break
                rows.append(r)
            frows = []
            for r in reversed(self.freq):
                if r[0] < t_from:
                    break
                frows.append(r)
            names = list(self.signals)
            buses = list(self.freq_buses)
        if not rows:
            return np.zeros(0), np.zeros((0, len(names))), names
        data = np.array(rows[::-1])
        t, Y = data[:, 0], data[:, 1:]
        if len(frows) < 2 or not buses:
            return t, Y, names
        F = np.array(frows[::-1])[:, :1 + len(buses)]
        F = F[np.argsort(F[:, 0], kind="stable")]
        tf = F[:, 0]
        keep = (t >= tf[0]) & (t <= tf[-1])
        if keep.sum() < 4:
            return t, Y, names
        t, Y = t[keep], Y[keep]
        cols, fn = [], []
        for j, bus in enumerate(buses):
            ok = np.isfinite(F[:, 1 + j])
            if ok.sum() < 2 or ok.sum() < FREQ_COVER * (tf[-1] - tf[0]) / max(np.median(np.diff(tf)), 1e-6):
                continue
            cols.append(np.interp(t, tf[ok], F[ok, 1 + j]))
            fn.append(f"f_{bus}")
        if cols:
            Y = np.column_stack([Y] + cols)
        return t, Y, names + fn

    def _mode_row(self, m, names: list[str]) -> dict:
        """One mode for the page: frequency, damping, validity, where it is largest (a line flow or
        an angle difference in its unit; a bus frequency when there is neither)."""
        sig = [c for c, n in enumerate(names) if not n.startswith("f_")] or list(range(len(names)))
        c = max(sig, key=lambda i: m.amplitude[i])
        return {"freq_hz": float(m.freq_hz), "damping": float(m.damping), "validity": float(m.validity),
                "valid": bool(m.validity >= VALID), "amplitude": float(m.amplitude[c]), "signal": names[c],
                "alarm": bool(m.validity >= VALID and m.damping < self.threshold)}

    def _shape(self, m, names: list[str]) -> dict:
        """Mode ``m``'s shape over the bus-frequency channels: per bus its area, amplitude [mHz]
        and phase [deg] against the largest one."""
        fc = [c for c, n in enumerate(names) if n.startswith("f_")]
        if not fc:
            return {}
        ref = max(fc, key=lambda c: abs(m.shape[c]))
        ph = np.angle(m.shape[fc] / m.shape[ref], deg=True) if abs(m.shape[ref]) > 0 else np.zeros(len(fc))
        buses = [int(names[c][2:]) for c in fc]
        return {"freq_hz": float(m.freq_hz), "damping": float(m.damping),
                "buses": buses, "areas": [self.freq_area.get(b, "") for b in buses],
                "amplitude_mhz": [float(1e3 * m.amplitude[c]) for c in fc], "phase_deg": [float(p) for p in ph]}

    def run_meter(self) -> None:
        """The mode meter on the last MODE_WINDOW s (call from a worker thread, not under the lock)."""
        with self.lock:
            if len(self.meter) < 50 or not self.signals:
                return
            t_end = self.meter[-1][0]
        t, Y, names = self.meter_data(t_end - MODE_WINDOW - 1.0)
        if t.size < 50:
            return
        lo = t[-1] - MODE_WINDOW
        if t[0] > lo + 1.0:
            lo = t[0]
        est = ringdown(t, Y, names, t_start=lo, t_end=t[-1], weights=_weights(names))
        band = [m for m in est.modes if BAND[0] <= m.freq_hz <= BAND[1]]
        modes = [self._mode_row(m, names) for m in band]
        order = sorted(range(len(modes)), key=lambda i: (not modes[i]["valid"], -modes[i]["amplitude"]))
        modes = [modes[i] for i in order]
        valid = [m for m in band if m.validity >= VALID]
        shape = self._shape(min(valid, key=lambda m: m.damping), names) if valid else {}
        with self.lock:
            self.modes = modes[:6]
            self.shape = shape
            n_f = sum(n.startswith("f_") for n in names)
            self.mode_note = est.note or (f"{est.t_start:.1f}-{est.t_end:.1f} s, order {est.order}, "
                                          f"{len(names) - n_f} flows/angles and {n_f} bus frequencies")
            vm = [m for m in modes if m["valid"]]
            if vm:
                w = min(vm, key=lambda m: m["damping"])
                self.mode_history.append((float(t[-1]), w["freq_hz"], w["damping"]))

    def run_ambient(self) -> None:
        """The ambient mode estimate on the last AMBIENT_S s (worker thread)."""
        with self.lock:
            if not self.meter or not self.signals:
                return
            t_end, t_first = self.meter[-1][0], self.meter[0][0]
        need = AMBIENT_SPAN * AMBIENT_LAGS_S
        if t_end - t_first < need:
            with self.lock:
                self.ambient_note = f"needs {need:g} s of data (has {t_end - t_first:.0f} s)"
            return
        t, Y, names = self.meter_data(t_end - AMBIENT_S)
        est = ambient(t, Y, names, t_start=max(t[0], t_end - AMBIENT_S), lags_s=AMBIENT_LAGS_S)
        modes = [self._mode_row(m, names) for m in est.modes if BAND[0] <= m.freq_hz <= BAND[1]]
        modes.sort(key=lambda m: (not m["valid"], -m["amplitude"]))
        with self.lock:
            self.ambient_modes = modes[:6]
            self.ambient_note = est.note or f"{est.t_start:.0f}-{est.t_end:.0f} s, order {est.order}"

    # ------------------------------------------------------------------ page side
    def controller_health(self, name: str, c: dict, st: dict) -> tuple[str | None, str]:
        """("lost" or None, why): lost when its liveliness token went while the run was going and it
        had not said "stopped", or when nothing was heard from it for LOST_SIM_S of sim time and
        LOST_WALL_S of wall time (ages frozen at the run's end, so a lost controller stays lost)."""
        if st.get("state") == "stopped":
            return None, ""
        g = self.gone.get(name)
        if g is not None and not g[1]:
            return "lost", f"liveliness token gone at t={g[0]:.2f} s"
        if c["heard_wall"] is None:
            return None, ""
        now = self.t_stop_wall if self.stopped and self.t_stop_wall is not None else self.clock()
        age_w, age_t = now - c["heard_wall"], self.t - c["heard_t"]
        if age_w > LOST_WALL_S and age_t > LOST_SIM_S:
            return "lost", f"nothing heard for {age_w:.1f} s ({age_t:.1f} s of sim time)"
        return None, ""

    def controller_rows(self) -> list[dict]:
        out = []
        for name, c in self.ctrl.items():
            st = self.status.get(name, {})
            lost, why = self.controller_health(name, c, st)
            late = c["t_cmd"] is None or self.t - c["t_cmd"] > SILENT_S
            if lost:
                state = "lost"
            elif self.stopped or st.get("state") == "stopped":
                state = "stopped"           # the run is over, or it ended cleanly
            elif late and self.t > 1.0:
                state = "silent"
                why = "no command for %.1f s of sim time" % (self.t - (c["t_cmd"] or 0.0))
            else:
                state = {"mpc": "ok", "predicting": "predicting"}.get(c["mode"], "fallback")
            est = {k: v for k, v in st.items() if k.startswith("est_")}
            out.append({"name": name, "state": state, "why": why, "mode": c["mode"], "t_cmd": c["t_cmd"],
                        "data_age_s": None if c.get("answers") is None else max(0.0, self.t - c["answers"]),
                        "heard_s": None if c["heard_t"] is None else max(0.0, self.t - c["heard_t"]),
                        "qp_ms": st.get("qp_us_median", None) and st["qp_us_median"] / 1e3,
                        "qp_ms_p99": st.get("qp_us_p99", None) and st["qp_us_p99"] / 1e3,
                        "process_state": st.get("state"), "estimator": est or None})
        return out

    def timeline(self) -> list[dict]:
        ev = []
        if self.scenario is not None:
            ev += [{"t": e.t, "what": e.describe(), "kind": "event"} for e in self.scenario.events]
        for f in self.faults.values():
            ok = any(a["accepted"] for a in f["acks"]) if f["acks"] else None
            par = ", ".join(f"{k}={v}" for k, v in (f.get("params") or {}).items())
            ev.append({"t": f.get("t_apply"), "what": f"{f.get('kind')} {par}", "kind": "fault", "id": f["id"],
                       "accepted": ok})
        ev += [{"t": n["t"], "what": f"{n['process']}: {n['note']}", "kind": "note"} for n in self.notes]
        return sorted(ev, key=lambda e: (e["t"] is None, e["t"] or 0.0))

    def snapshot(self) -> dict:
        with self.lock:
            S = np.array(self.strip) if self.strip else np.zeros((0, 1))
            n_sig, n_spd = len(self.signals), len(self.speed_names)
            latest = {}
            if self.strip:
                last = self.strip[-1]
                latest = {name: float(last[1 + i]) for i, name in enumerate(self.signals)}
                latest["t"] = float(last[0])
            snap = {
                "t": self.t, "stopped": self.stopped, "threshold": self.threshold,
                "strip": {"t": S[:, 0].round(4).tolist() if S.shape[0] else [],
                          "signals": {name: S[:, 1 + i].round(6).tolist() for i, name in enumerate(self.signals)},
                          "speeds": {name: S[:, 1 + n_sig + j].round(7).tolist() for j, name in enumerate(self.speed_names)},
                          "spread": S[:, 1 + n_sig + n_spd].round(7).tolist() if S.shape[0] else []},
                "latest": latest,
                "modes": list(self.modes), "mode_note": self.mode_note, "mode_shape": dict(self.shape),
                "ambient_modes": list(self.ambient_modes), "ambient_note": self.ambient_note,
                "mode_history": [list(h) for h in self.mode_history],
                "alarm": any(m["alarm"] for m in self.modes),
                "controllers": self.controller_rows(),
                "timeline": self.timeline(),
                "counts": dict(self.counts), "viewers": self.viewers,
            }
        return snap


# ---------------------------------------------------------------------------------------- serving


def missing_packages() -> list[str]:
    """The dashboard's packages that are not installed (pip install -e '.[dashboard]')."""
    import importlib.util

    return [m for m in ("starlette", "uvicorn", "websockets", "plotly") if importlib.util.find_spec(m) is None]


def plotly_js() -> Path:
    """plotly.min.js of the installed plotly package."""
    import plotly

    p = Path(plotly.__file__).parent / "package_data" / "plotly.min.js"
    if not p.is_file():
        raise FileNotFoundError(f"plotly is installed without its bundled plotly.min.js ({p})")
    return p


def make_app(view: LiveView, rate: float = 5.0, title: str = "gridmpc"):
    """The Starlette app: / (the page), /plotly.min.js, /api/state, /ws (snapshots at ``rate`` Hz)."""
    from starlette.applications import Starlette
    from starlette.responses import FileResponse, HTMLResponse, JSONResponse
    from starlette.routing import Route, WebSocketRoute
    from starlette.websockets import WebSocketDisconnect

    from .dashboard_page import PAGE

    js = plotly_js()
    page = PAGE.replace("__TITLE__", title).replace("__RATE__", f"{rate:g}")

    async def index(request):
        return HTMLResponse(page)

    async def plotly_file(request):
        return FileResponse(js, media_type="application/javascript")

    async def state(request):
        return JSONResponse(view.snapshot())

    async def ws(websocket):
        await websocket.accept()
        period = 1.0 / rate
        view.viewer(+1)
        try:
            while True:
                t0 = time.monotonic()
                await websocket.send_text(json.dumps(view.snapshot(), allow_nan=False))
                await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            return
        finally:
            view.viewer(-1)

    return Starlette(routes=[Route("/", index), Route("/plotly.min.js", plotly_file), Route("/api/state", state),
                             WebSocketRoute("/ws", ws)])


def _clean(obj):
    """NaN and inf -> None (JSON has neither); numpy scalars -> Python's."""
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


class Feeder(threading.Thread):
    """Receives from the bus into the view, and runs the mode meter once a second."""

    def __init__(self, bus, view: LiveView):
        super().__init__(daemon=True, name="dashboard-bus")
        self.bus, self.view = bus, view
        self.stop = threading.Event()

    def run(self) -> None:
        last_meter = last_ambient = 0.0
        while not self.stop.is_set():
            got = self.bus.recv(timeout=0.1)
            until = time.monotonic() + DRAIN_S      # a steady stream must not hold off the rest
            while got is not None:
                kind, _key, msg, _tw = got
                self.view.on_message(kind, msg)
                got = self.bus.recv(timeout=0.0) if not self.stop.is_set() and time.monotonic() < until else None
            self.view.set_alive(self.bus.alive)
            if time.monotonic() - last_meter >= MODE_EVERY:
                last_meter = time.monotonic()
                try:
                    self.view.run_meter()
                except Exception as exc:  # noqa: BLE001 - the meter must never stop the view
                    with self.view.lock:
                        self.view.mode_note = f"mode meter failed: {type(exc).__name__}: {exc}"
            if time.monotonic() - last_ambient >= AMBIENT_EVERY:
                last_ambient = time.monotonic()
                try:
                    self.view.run_ambient()
                except Exception as exc:  # noqa: BLE001
                    with self.view.lock:
                        self.view.ambient_note = f"ambient estimate failed: {type(exc).__name__}: {exc}"


def serve(cfg, port: int = 8050, rate: float = 5.0, threshold: float = THRESHOLD, log=None) -> int:
    """Run the dashboard of the run configured by ``cfg`` until SIGINT/SIGTERM."""
    import uvicorn

    from area_controller.areas import load_areas

    from .bus import Bus
    from .context import build_context

    ctx = build_context(cfg)
    try:
        areas = load_areas(cfg.run.areas, ctx.ps)
    except Exception:  # noqa: BLE001 - no angle differences then
        areas = None
    view = LiveView(ctx.ps, areas, ctx.scenario, cfg.controllers(), threshold)
    bus = Bus(cfg, "dashboard", ctx.registry())
    k = bus.keys
    for key in (k.trace(), k.ctrl_all(), k.status_all(), k.fault(), k.fault_ack(), k.pdc_all()):
        bus.subscribe(key)
    bus.watch_alive()
    feeder = Feeder(bus, view)
    feeder.start()
    app = make_app(_CleanView(view), rate, f"gridmpc {cfg.run.scheme} / {cfg.run.scenario} (run {cfg.run.id})")
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=int(port), log_level="warning",
                                           ws="websockets-sansio", lifespan="off"))
    if log is not None:
        log.warning("dashboard of run %s on http://127.0.0.1:%d/", cfg.run.id, port)
    print(f"dashboard: http://127.0.0.1:{port}/", flush=True)
    try:
        server.run()
    finally:
        feeder.stop.set()
        feeder.join(timeout=2.0)
        bus.close()
    return 0


class _CleanView:
    """The view with NaN-free snapshots."""

    def __init__(self, view: LiveView):
        self.view = view

    def snapshot(self) -> dict:
        return _clean(self.view.snapshot())

    def viewer(self, delta: int) -> None:
        self.view.viewer(delta)
