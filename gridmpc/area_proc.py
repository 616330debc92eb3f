"""An area-controller process (or the central one): subscribes only to its own area's data.

It keeps the last AreaState and the recent measurement sets of its area. When the set of a control
instant t_k arrives it computes its move from the state of t_k (if that arrived no later than the
set) and its tie-line PMUs at t_k and t_k - 20 ms, and publishes a ControlCommand answering t_k,
stamped (lockstep) with the set's release time. Missing or unusable data give a zero move in mode
"fallback" (counted); the controller never stops on a bad message.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np

from bus_schemas import ControlCommand, Status, layout_hash

from .bus import Bus
from .context import RunContext
from .control import ControllerRuntime, MissingMeasurement

TOL = 1e-6


class AreaProcess:
    def __init__(self, ctx: RunContext, name: str, log):
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.name = name
        self.log = log
        match = [b for b in ctx.bundles if b.name == name]
        if not match:
            raise SystemExit(f"no controller named {name!r} in scheme {ctx.cfg.run.scheme}")
        self.bundle = match[0]
        self.rt = ControllerRuntime(self.bundle)
        spec = [s for s in ctx.specs if s.name == name][0]
        self.layout = layout_hash(spec.state_names)
        self.state = None            # (AreaState, arrival)
        self.sets: dict[float, tuple] = {}  # stamp -> (MeasurementSet, release)
        self.counters = Counter()
        self.lockstep = self.cfg.run.clock == "lockstep"
        self.dt = self.cfg.run.control_period
        if not self.lockstep and self.bundle.mpc.settings.deadline is None:
            # real time: a solve slower than the control period is too late to use
            self.bundle.mpc.settings.deadline = self.dt

    def is_instant(self, t: float) -> bool:
        k = round(t / self.dt)
        return abs(t - k * self.dt) < TOL

    def on_state(self, s) -> None:
        if s.layout != self.layout or s.x.shape[0] != len(self.bundle.estimator.cols):
            self.counters["bad_state_layout"] += 1
            return
        self.state = (s, s.t_send)

    def on_set(self, bus: Bus, m) -> None:
        stamp = round(m.t_meas, 9)
        self.sets[stamp] = (m, m.t_send)
        for old in [k for k in self.sets if k < m.t_meas - 1.0]:
            del self.sets[old]
        if self.is_instant(m.t_meas):
            if "STATE" not in m.missing:
                self._await_state(bus, m.t_meas)
            self.act(bus, m)

    def _await_state(self, bus: Bus, t: float) -> None:
        """The set says the state of t was delivered: it may still be in flight on its own key."""
        deadline = time.monotonic() + 1.0
        while (self.state is None or abs(self.state[0].t_meas - t) > TOL) and time.monotonic() < deadline:
            got = bus.recv(timeout=0.05)
            if got is None:
                continue
            kind, _key, msg, _tw = got
            if kind == "dstate":
                self.on_state(msg)
            elif kind == "pdc":
                self.sets[round(msg.t_meas, 9)] = (msg, msg.t_send)

    def act(self, bus: Bus, m) -> None:
        t = m.t_meas
        t_calc = m.t_send if self.lockstep else time.time()
        u = np.zeros(len(self.bundle.u_index))
        mode = "fallback"
        st = self.state
        x = y = None
        if st is None or abs(st[0].t_meas - t) > TOL:
            self.counters["missing_state"] += 1
        else:
            x, y = st[0].x, st[0].y
            if self.lockstep and st[1] > t_calc:
                t_calc = st[1]          # the controller waits for its state snapshot to arrive
        now = {f.pmu_id: f for f in m.frames}
        prev_set = self.sets.get(round(max(t - self.rt.tau, 0.0), 9))
        prev = {f.pmu_id: f for f in prev_set[0].frames} if prev_set else None
        if t - self.rt.tau < -TOL:
            prev = now
        try:
            info = self.rt.step(t, x, y, now, prev)
            u, mode = info.u, info.mode
        except MissingMeasurement as exc:
            self.counters["missing_measurement"] += 1
            self.log.info("t=%.2f: %s", t, exc)
        self.counters[f"mode_{mode}"] += 1
        cmd = ControlCommand(sender=self.name, seq=bus.next_seq(), t_meas=t, t_send=t_calc, area=self.name, u=u,
                             input_names=tuple(self.bundle.model.input_names), mode=mode, answers=t)
        bus.publish(bus.keys.ctrl(self.name), cmd)
        self.counters["commands"] += 1

    def status(self, bus: Bus, state: str) -> None:
        c = dict(self.counters)
        c.update(bus.counters())
        c.update({f"mpc_{k}": v for k, v in self.bundle.mpc.stats.items()})
        ts = np.asarray(self.bundle.mpc.solve_times)
        if ts.size:
            c["qp_us_median"] = int(np.median(ts) * 1e6)
            c["qp_us_p99"] = int(np.percentile(ts, 99) * 1e6)
            c["qp_us_max"] = int(ts.max() * 1e6)
        bus.publish(bus.keys.status(self.name), Status(sender=self.name, seq=bus.next_seq(), t_meas=0.0,
                                                       t_send=time.time(), process=self.name, state=state,
                                                       counters={k: int(v) for k, v in c.items()}))

    def run(self, bus: Bus) -> int:
        last = 0.0
        while True:
            got = bus.recv(timeout=0.5)
            if got is not None:
                kind, _key, msg, _tw = got
                if kind == "dstate":
                    self.on_state(msg)
                elif kind == "pdc":
                    self.on_set(bus, msg)
                elif kind == "clock" and msg.phase == "stop":
                    self.status(bus, "stopped")
                    time.sleep(0.2)
                    return 0
            if time.monotonic() - last > 1.0:
                self.status(bus, "running")
                last = time.monotonic()


def main(ctx: RunContext, name: str, log) -> int:
    proc = AreaProcess(ctx, name, log)
    with Bus(ctx.cfg, name, ctx.registry()) as bus:
        k = bus.keys
        for key in (k.dstate(name), k.pdc(name), k.clock()):
            bus.subscribe(key)
        bus.declare_alive()
        return proc.run(bus)
