"""The plant process: simulator, PMUs and the clock of the run.

Every control instant t_k it publishes the PMU frames of (t_k-1, t_k], one AreaState per controller,
the time-series rows for the recorder and a ClockTick. Commands come back as Deliveries (from the
WAMS) and are applied from their ``t_apply`` on (zero-order hold), clipped to the input bound
(counted). A command is rejected (counted) if it does not come from its area's controller, names
other inputs, or repeats or goes back in sequence.

``lockstep``: before integrating past t_k the plant waits until every live controller's command
answering t_k has been delivered (or reported lost), at most ``timeout_s`` of wall time (counted).
``realtime``: the plant is paced to the wall clock (times ``speed``) and applies each command when it
arrives; commands applied after the next control instant are counted as late.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np

from bus_schemas import AreaState, ClockTick, Delivery, PMUFrame, Status, Trace, layout_hash

from .bus import Bus
from .context import RunContext
from .driver import PlantDriver
from .results import timeseries_table

TOL = 1e-9


def frame_of(r, sender: str, seq: int, t_send: float) -> PMUFrame:
    return PMUFrame(sender=sender, seq=seq, t_meas=r.t, t_send=t_send, pmu_id=r.pmu_id, area=r.area, bus=r.bus,
                    vm=r.vm, va=r.va, freq=r.freq, rocof=r.rocof, line_ids=tuple(r.line_ids), p=r.p, q=r.q,
                    gen_speed=r.gen_speed, gen_angle=r.gen_angle, flags=r.flags)


class PlantProcess:
    def __init__(self, ctx: RunContext, log):
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.log = log
        self.driver = PlantDriver(ctx.ps, ctx.scenario, ctx.specs, step=self.cfg.run.step,
                                  pmu_rate=self.cfg.wams.pmu_rate, seed=self.cfg.run.seed)
        self.layouts = {s.name: layout_hash(s.state_names) for s in ctx.specs}
        self.counters = Counter()
        self.answered = {s.name: -1.0 for s in ctx.specs}
        self.last_seq = {s.name: -1 for s in ctx.specs}
        self.trace_at = 0
        self.cols = None

    # ------------------------------------------------------------------ messages
    def on_delivery(self, d: Delivery) -> None:
        spec = self.driver.specs.get(d.area)
        if spec is None:
            self.counters["rejected_area"] += 1
            return
        if d.origin != d.area:
            self.counters["rejected_sender"] += 1
            self.log.warning("command for %s from %s rejected", d.area, d.origin)
            return
        if d.origin_seq <= self.last_seq[d.area]:
            self.counters["rejected_seq"] += 1
            return
        self.last_seq[d.area] = d.origin_seq
        self.answered[d.area] = max(self.answered[d.area], d.answers)
        if d.lost:
            self.counters["cmd_lost"] += 1
            return
        if tuple(d.input_names) != tuple(spec.input_names):
            self.counters["rejected_inputs"] += 1
            return
        t_apply = d.t_apply if self.cfg.run.clock == "lockstep" else self.driver.sim.t
        if self.cfg.run.clock == "realtime" and t_apply > d.answers + self.cfg.run.control_period + TOL:
            self.counters["late"] += 1
        before = self.driver.clipped
        self.driver.schedule(d.area, t_apply, d.u)
        self.counters["clipped"] += self.driver.clipped - before
        self.counters["applied"] += 1

    def drain(self, bus: Bus, timeout: float = 0.0) -> None:
        while True:
            got = bus.recv(timeout=timeout)
            if got is None:
                return
            kind, _key, msg, _tw = got
            if kind == "act":
                self.on_delivery(msg)
            timeout = 0.0

    # ------------------------------------------------------------------ publishing
    def publish_instant(self, bus: Bus, t: float, k: int, readings, stop: bool) -> None:
        keys = bus.keys
        t_send = t if self.cfg.run.clock == "lockstep" else time.time()
        for r in readings:
            bus.publish(keys.pmu(r.area, r.pmu_id), frame_of(r, "plant", bus.next_seq(), t_send))
        if not stop:
            for s in self.ctx.specs:
                x, y = self.driver.area_state(s.name)
                bus.publish(keys.state(s.name), AreaState(sender="plant", seq=bus.next_seq(), t_meas=t, t_send=t_send,
                                                          area=s.name, x=x, layout=self.layouts[s.name], y=y))
        self.publish_trace(bus, t, t_send)
        bus.publish(keys.clock(), ClockTick(sender="plant", seq=bus.next_seq(), t_meas=t, t_send=t_send, k=k,
                                            period=self.cfg.run.control_period, phase="stop" if stop else "tick"))

    def publish_trace(self, bus: Bus, t: float, t_send: float) -> None:
        rec = self.driver.sim.rec
        if rec.n <= self.trace_at:
            return
        cols, data = timeseries_table(self.ctx.ps, rec, with_inputs=True, start=self.trace_at)
        self.trace_at = rec.n
        for i in range(0, data.shape[0], 2000):
            chunk = data[i:i + 2000]
            bus.publish(bus.keys.trace(), Trace(sender="plant", seq=bus.next_seq(), t_meas=float(chunk[-1, 0]),
                                                t_send=t_send, columns=tuple(cols), data=chunk.ravel()))

    def status(self, bus: Bus, state: str, note: str = "") -> None:
        c = dict(self.counters)
        c.update(bus.counters())
        c["applied_inputs"] = self.driver.applied
        bus.publish(bus.keys.status("plant"), Status(sender="plant", seq=bus.next_seq(), t_meas=self.driver.sim.t,
                                                     t_send=time.time(), process="plant", state=state,
                                                     counters={k: int(v) for k, v in c.items()}, note=note))

    # ------------------------------------------------------------------ main loop
    def run(self, bus: Bus) -> int:
        cfg = self.cfg
        dt = cfg.run.control_period
        T = cfg.run.duration
        n = int(round(T / dt))
        lockstep = cfg.run.clock == "lockstep"
        expected = set(self.answered)
        wall0 = time.monotonic()
        for k in range(n + 1):
            t = min(k * dt, T)
            if lockstep:
                readings = self.driver.advance(t)
            else:
                readings = self._advance_realtime(bus, t, wall0)
            stop = k == n
            if stop:
                self.driver.sim.finish()
            self.publish_instant(bus, t, k, readings, stop)
            if k % 10 == 0 or stop:
                self.status(bus, "stopped" if stop else "running")
            if stop:
                break
            if lockstep:
                deadline = time.monotonic() + cfg.run.timeout_s
                while True:
                    live = {a for a in expected if a in bus.alive}
                    if all(self.answered[a] >= t - TOL for a in live):
                        break
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.counters["timeouts"] += 1
                        self.log.warning("t=%.2f: no command from %s within %.1f s", t,
                                         sorted(a for a in live if self.answered[a] < t - TOL), cfg.run.timeout_s)
                        break
                    self.drain(bus, timeout=min(left, 0.5))
            else:
                self.drain(bus)
        return 0

    def _advance_realtime(self, bus: Bus, t_end: float, wall0: float):
        """Advance to t_end in PMU intervals paced by the wall clock, applying commands as they come."""
        readings = []
        speed = self.cfg.run.speed
        d = self.driver
        while d.sim.t < t_end - TOL:
            t_next = min(t_end, d.sim.t + d.pmu_dt)
            readings.extend(d.advance(t_next))
            # frames go out as they are measured
            keys = bus.keys
            for r in readings:
                bus.publish(keys.pmu(r.area, r.pmu_id), frame_of(r, "plant", bus.next_seq(), time.time()))
            readings = []
            lag = wall0 + t_next / speed - time.monotonic()
            if lag > 0:
                self.drain(bus, timeout=lag)
            else:
                self.counters["behind"] += 1
            self.drain(bus)
        return readings


def main(ctx: RunContext, log) -> int:
    proc = PlantProcess(ctx, log)
    cfg = ctx.cfg
    with Bus(cfg, "plant", ctx.registry()) as bus:
        bus.subscribe(bus.keys.act_all())
        bus.declare_alive()
        bus.watch_alive()
        others = set(cfg.processes()) - {"plant"}
        if not bus.wait_for(others, cfg.run.startup_s):
            log.error("processes %s did not join within %.0f s", sorted(others - bus.alive), cfg.run.startup_s)
            proc.status(bus, "stopped", note="startup timeout")
            return 3
        time.sleep(0.2)  # let the subscribers' declarations propagate
        rc = proc.run(bus)
        time.sleep(0.2)
        return rc
