"""``gridmpc dashboard``: the live operator view of a distributed run, a web page on 127.0.0.1.

The dashboard is one more subscriber on the run's bus (Trace rows, controllers' commands and
statuses, faults and their answers, liveliness): it publishes nothing, declares no liveliness
token, and nobody waits for it, so the control loop cannot notice it. A thread receives from the
bus into :class:`LiveView` (bounded buffers); a Starlette app served by uvicorn sends the page, the
plotting library (plotly's ``plotly.min.js``, served from the installed plotly package) and, over
a websocket, a JSON snapshot of the view ``rate`` times a second (5 by default). ``/api/state``
gives the same snapshot once.

What it shows: the tie-line flows and the areas' centre-of-inertia angle differences as strip
charts, the areas' centre-of-inertia speeds and their spread, the mode meter
(:func:`wams.modemeter.ringdown` over the last ``MODE_WINDOW`` s, once a second) with its valid
inter-area modes and an alarm when one is damped less than ``threshold`` (5 % by default), each
controller's state -- ok (MPC), predicting (bridging missing data), fallback (zero input) or
silent (no command for ``SILENT_S`` sim seconds, or its liveliness token gone) -- with its QP time,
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

from wams.modemeter import VALID, ringdown

from ..measured_modes import BAND, flow_columns

STRIP_S = 30.0        # s of sim time kept in the strip charts
STRIP_DT = 0.1        # s between strip-chart points
METER_DT = 0.02       # s between the mode meter's samples (the PMU rate)
MODE_WINDOW = 10.0    # s: the mode meter's window
MODE_EVERY = 1.0      # wall s between two mode-meter runs
SILENT_S = 0.5        # sim s without a command: the controller is silent
MAX_NOTES = 200
THRESHOLD = 0.05
MAX_FLOWS = 8         # line flows shown (the ties first, then the case's other monitored lines)


class LiveView:
    """What the page shows, fed by :meth:`on_message` (bus thread), read by :meth:`snapshot`."""

    def __init__(self, ps=None, areas=None, scenario=None, controllers=(), threshold: float = THRESHOLD):
        self.lock = threading.Lock()
        self.ps, self.areas, self.scenario = ps, areas, scenario
        self.threshold = float(threshold)
        self.controllers = list(controllers)
        self.cols: list[str] | None = None
        self.signals: list[str] = []          # tie flows and angle differences, in chart order
        self.speed_names: list[str] = []      # area centre-of-inertia speeds
        self.strip: deque = deque()           # rows [t, signals..., speeds..., spread]
        self.meter: deque = deque()           # rows [t, signals...] at METER_DT
        self.t = 0.0                          # latest plant time seen [s]
        self.t_strip = -math.inf
        self.t_meter = -math.inf
        self.ctrl: dict[str, dict] = {c: {"mode": None, "t_cmd": None, "state": None, "alive": None}
                                      for c in self.controllers}
        self.status: dict[str, dict] = {}
        self.faults: dict[str, dict] = {}
        self.notes: deque = deque(maxlen=MAX_NOTES)
        self.modes: list[dict] = []
        self.mode_history: deque = deque(maxlen=600)   # (t, freq, damping) of the least damped valid mode
        self.mode_note = "waiting for data"
        self.stopped = False
        self.alive: set[str] = set()          # processes with a liveliness token (Feeder)
        self.alive_known = False              # False until the Feeder has looked
        self.counts = {"trace": 0, "rows": 0, "ctrl": 0, "status": 0, "fault": 0}
        self._plan = None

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
            while self.meter and self.meter[0][0] < self.t - MODE_WINDOW - 1.0:
                self.meter.popleft()

    def on_ctrl(self, cmd) -> None:
        with self.lock:
            self.counts["ctrl"] += 1
            c = self.ctrl.setdefault(cmd.area, {"mode": None, "t_cmd": None, "state": None, "alive": None})
            if c["t_cmd"] is None or cmd.t_meas >= c["t_cmd"]:
                c.update(mode=cmd.mode, t_cmd=float(cmd.t_meas), answers=float(cmd.answers))

    def on_status(self, st) -> None:
        with self.lock:
            self.counts["status"] += 1
            self.status[st.process] = {"state": st.state, "t": st.t_meas, **st.counters}
            if st.process in self.ctrl:
                self.ctrl[st.process]["state"] = st.state
            if st.process == "plant" and st.state == "stopped":
                self.stopped = True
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

    def on_message(self, kind: str, msg) -> None:
        if kind == "trace":
            self.on_trace(msg)
        elif kind == "ctrl":
            self.on_ctrl(msg)
        elif kind == "status":
            self.on_status(msg)
        elif kind == "fault":
            self.on_fault(msg)
        elif kind == "fault_ack":
            self.on_ack(msg)

    # ------------------------------------------------------------------ mode meter
    def run_meter(self) -> None:
        """The mode meter on the last MODE_WINDOW s (call from a worker thread, not under the lock)."""
        with self.lock:
            if len(self.meter) < 50 or not self.signals:
                return
            data = np.array(self.meter)
            names = list(self.signals)
        t = data[:, 0]
        lo = t[-1] - MODE_WINDOW
        if t[0] > lo + 1.0:
            lo = t[0]
        est = ringdown(t, data[:, 1:], names, t_start=lo, t_end=t[-1])
        modes = []
        for m in est.modes:
            if not BAND[0] <= m.freq_hz <= BAND[1]:
                continue
            c = int(np.argmax(m.amplitude))
            modes.append({"freq_hz": float(m.freq_hz), "damping": float(m.damping), "validity": float(m.validity),
                          "valid": bool(m.validity >= VALID), "amplitude": float(m.amplitude[c]), "signal": names[c],
                          "alarm": bool(m.validity >= VALID and m.damping < self.threshold)})
        modes.sort(key=lambda m: (not m["valid"], -m["amplitude"]))
        with self.lock:
            self.modes = modes[:6]
            self.mode_note = est.note or f"{est.t_start:.1f}-{est.t_end:.1f} s, order {est.order}"
            valid = [m for m in modes if m["valid"]]
            if valid:
                w = min(valid, key=lambda m: m["damping"])
                self.mode_history.append((float(t[-1]), w["freq_hz"], w["damping"]))

    # ------------------------------------------------------------------ page side
    def controller_rows(self) -> list[dict]:
        out = []
        for name, c in self.ctrl.items():
            st = self.status.get(name, {})
            gone = self.alive_known and name not in self.alive
            late = c["t_cmd"] is None or self.t - c["t_cmd"] > SILENT_S
            if self.stopped:
                state = "stopped"           # the run is over
            elif gone or st.get("state") == "stopped" or (late and self.t > 1.0):
                state = "silent"
            else:
                state = {"mpc": "ok", "predicting": "predicting"}.get(c["mode"], "fallback")
            est = {k: v for k, v in st.items() if k.startswith("est_")}
            out.append({"name": name, "state": state, "mode": c["mode"], "t_cmd": c["t_cmd"],
                        "data_age_s": None if c.get("answers") is None else max(0.0, self.t - c["answers"]),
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
                "modes": list(self.modes), "mode_note": self.mode_note,
                "mode_history": [list(h) for h in self.mode_history],
                "alarm": any(m["alarm"] for m in self.modes),
                "controllers": self.controller_rows(),
                "timeline": self.timeline(),
                "counts": dict(self.counts),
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
        try:
            while True:
                t0 = time.monotonic()
                await websocket.send_text(json.dumps(view.snapshot(), allow_nan=False))
                await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))
        except (WebSocketDisconnect, RuntimeError, ConnectionError):
            return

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
        last_meter = 0.0
        while not self.stop.is_set():
            got = self.bus.recv(timeout=0.1)
            while got is not None:
                kind, _key, msg, _tw = got
                self.view.on_message(kind, msg)
                got = self.bus.recv(timeout=0.0) if not self.stop.is_set() else None
            with self.view.lock:
                self.view.alive = set(self.bus.alive)
                self.view.alive_known = True
            if time.monotonic() - last_meter >= MODE_EVERY:
                last_meter = time.monotonic()
                try:
                    self.view.run_meter()
                except Exception as exc:  # noqa: BLE001 - the meter must never stop the view
                    with self.view.lock:
                        self.view.mode_note = f"mode meter failed: {type(exc).__name__}: {exc}"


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
    for key in (k.trace(), k.ctrl_all(), k.status_all(), k.fault(), k.fault_ack()):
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
