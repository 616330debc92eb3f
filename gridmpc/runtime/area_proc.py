"""An area-controller process (or the central one): subscribes only to its own area's data.

It keeps the last AreaState and the recent measurement sets of its area. When the set of a control
instant t_k arrives it computes its move from the state of t_k (if that arrived no later than the
set) and its tie-line PMUs at t_k and t_k - 20 ms, and publishes a ControlCommand answering t_k,
stamped (lockstep) with the set's release time. Unusable data are treated as missing and bridged
with the model's prediction for a few periods (``gridmpc.control``); after that the move is zero in
mode "fallback" (counted, and announced in a Status note with the reason); the controller never
stops on a bad message. A set whose data are older than ``RunConfig.max_meas_age()`` when the move
is computed (a latency spike) is stale and treated as missing. After a stall (a hang, a slow start) it answers only the newest control
instant waiting in its queue and skips the older ones (counted as ``skipped_backlog``); in real time
a set older than one control period is stale and skipped too. It stops when the plant reports
"stopped" (status/plant), or when the plant has been gone for ``PLANT_GONE_S``.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import replace

import numpy as np

from bus_schemas import ControlCommand, Trace, layout_hash
from plant.errors import SettingsError
from plant.timing import TIME_TOL, is_instant

from .bus import Bus
from ..metrics import estimate_table
from .status import publish_status
from .context import RunContext
from ..control import ControllerRuntime, MissingMeasurement, gen_trip_note, no_model_note, rebuild_for_lines
from ..driver import PlantDriver

PLANT_GONE_S = 5.0   # wall s without the plant's liveliness token before a controller stops


class ControllerProcess:
    def __init__(self, ctx: RunContext, name: str, log):
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.name = name
        self.log = log
        match = [b for b in ctx.bundles if b.name == name]
        if not match:
            raise SettingsError(f"no controller named {name!r} in scheme {ctx.cfg.run.scheme} "
                                f"(controllers: {', '.join(b.name for b in ctx.bundles) or 'none'})")
        self.bundle = match[0]
        self.rt = ControllerRuntime(self.bundle, tau=1.0 / self.cfg.wams.pmu_rate)
        spec = [s for s in ctx.specs if s.name == name][0]
        self.layout = layout_hash(spec.state_names)
        self.state = None            # (AreaState, arrival)
        self.sets: dict[float, tuple] = {}  # stamp -> (MeasurementSet, release)
        self.counters = Counter()
        self.est_at = 0              # state estimates already published (entries of dse.history)
        self.lockstep = self.cfg.run.clock == "lockstep"
        self.dt = self.cfg.run.control_period
        self.mode = "mpc"
        self.t_last = 0.0            # latest control instant answered [s]
        self.deferred: list = []     # messages received while waiting for a state snapshot
        self.max_age = self.cfg.max_meas_age()
        self._realtime_deadline(self.bundle)
        self.model_lines: frozenset = frozenset()   # lines out of service the model is built for
        self.stopped: str | None = None             # why the controller stopped (a generator trip)
        gen_trip_note(frozenset(), self.cfg.run.after_gen_trip)   # checks the policy

    def _realtime_deadline(self, bundle) -> None:
        if not self.lockstep and bundle.mpc.settings.deadline is None:
            # real time: a solve slower than the control period is too late to use
            bundle.mpc.settings.deadline = self.dt

    def follow_gen_trips(self, bus: Bus, s, t: float) -> None:
        """Stop (zero from now on, PSSs only) once the snapshot reports a generator trip, unless the
        run says keep (:func:`gridmpc.control.gen_trip_note`, as the in-process runner does)."""
        if self.stopped or not s.gens_out:
            return
        gens = PlantDriver.gen_numbers(s.gens_out)
        unknown = sorted(gens - {int(g) for g in self.ctx.ps.gen_numbers})
        if unknown:       # a snapshot naming machines the case does not have is bad data, not a trip
            self.counters["bad_gens_out"] += 1
            self.log.warning("t=%.2f: state snapshot reports unknown generators %s tripped: ignored", t, unknown)
            return
        self.stopped = gen_trip_note(gens, self.cfg.run.after_gen_trip)
        if self.stopped:
            self.counters["stopped_gen_trip"] += 1
            self.log.warning("t=%.2f: %s", t, self.stopped)

    def follow_topology(self, bus: Bus, s, t: float) -> None:
        """Rebuild the controller when the snapshot's lines out of service differ from its model's
        (:func:`gridmpc.control.rebuild_for_lines`, as the in-process runner does)."""
        if not self.cfg.run.update_models:
            return
        try:
            rows = PlantDriver.line_rows(s.lines_out, self.ctx.ps.case.n("line"))
        except ValueError as exc:
            self.counters["bad_lines_out"] += 1
            self.log.warning("t=%.2f: %s", t, exc)
            return
        if rows == self.model_lines:
            return
        self.model_lines = rows
        r = self.cfg.run
        new, note = rebuild_for_lines(self.ctx.ps, rows, [self.bundle], r.scheme, r.areas, self.ctx.settings,
                                      estimator=r.estimator, only=self.name, state=r.state, pmu_noise=r.pmu_noise)
        self.counters["model_rebuilds" if new is not None else "model_rebuilds_refused"] += 1
        if new is not None:
            self.bundle = new[0]
            self._realtime_deadline(self.bundle)
            self.rt = ControllerRuntime(self.bundle, tau=1.0 / self.cfg.wams.pmu_rate)
        self.status(bus, "running" if self.mode == "mpc" else "degraded", note=f"t={t:.2f}: {note}")
        if new is None and not self.stopped:
            self.stopped = no_model_note(note, r.after_gen_trip)
            if self.stopped:
                self.counters["stopped_no_model"] += 1
                self.log.warning("t=%.2f: %s", t, self.stopped)

    def is_instant(self, t: float) -> bool:
        return is_instant(t, self.dt)

    def on_state(self, s, signed=None) -> None:
        """``signed``: the plant's own snapshot relayed inside the WAMS's copy, its signature verified
        by the bus (auth on). The topology (lines and generators out) is taken from it, so that
        only the plant can make a controller rebuild or stop; the values are the WAMS's copy (the
        measurement path, where measurement faults are injected). A copy without it, or of another
        instant, is refused (``rejected_unsigned_state``, ``rejected_state_relay``)."""
        if self.cfg.bus.auth:
            if signed is None:
                self.counters["rejected_unsigned_state"] += 1
                return
            if signed.sender != "plant" or signed.area != s.area or signed.t_meas != s.t_meas:
                self.counters["rejected_state_relay"] += 1
                return
            if signed.lines_out != s.lines_out or signed.gens_out != s.gens_out:
                self.counters["state_topology_replaced"] += 1
                s = replace(s, lines_out=signed.lines_out, gens_out=signed.gens_out)
        if s.layout != self.layout or s.x.shape[0] != len(self.bundle.ext_pos):
            self.counters["bad_state_layout"] += 1
            return
        self.state = (s, s.t_send)

    def store_set(self, m) -> None:
        self.sets[round(m.t_meas, 9)] = (m, m.t_send)
        for old in [k for k in self.sets if k < m.t_meas - 1.0]:
            del self.sets[old]

    def on_set(self, bus: Bus, m) -> None:
        self.store_set(m)
        if self.is_instant(m.t_meas):
            self.answer(bus, m)

    def answer(self, bus: Bus, m) -> None:
        if m.t_meas >= self.cfg.run.duration - TIME_TOL:
            return                      # the run ends at this instant: nothing will apply a move
        if not self.lockstep and time.time() - m.t_send > self.dt:
            self.counters["skipped_stale"] += 1
            return
        if "STATE" not in m.missing:
            self._await_state(bus, m.t_meas)
        self.act(bus, m)

    def _await_state(self, bus: Bus, t: float) -> None:
        """The set says the state of t was delivered: it may still be in flight on its own key."""
        deadline = time.monotonic() + 1.0
        while (self.state is None or abs(self.state[0].t_meas - t) > TIME_TOL) and time.monotonic() < deadline:
            got = bus.recv(timeout=0.05)
            if got is None:
                continue
            kind, _key, msg, _tw = got
            if kind == "dstate":
                self.on_state(msg, getattr(got, "inner", None))
            else:
                self.deferred.append(got)     # handled by the main loop afterwards

    def series(self, t: float):
        """The stored sets of the reporting instants the state estimator has not seen, up to t, as
        (stamp, {pmu id: frame}) in time order (None without a state estimator)."""
        dse = self.rt.dse
        if dse is None:
            return None
        lo = -1.0 if dse.t is None else round(dse.t, 9)
        return [(k, {f.pmu_id: f for f in self.sets[k][0].frames}) for k in sorted(self.sets)
                if lo < k <= round(t, 9) + 1e-12]

    def age(self, m, t_calc: float) -> float:
        """Age of a set's data when the move is computed [s]: release minus measurement time in
        lockstep, wall time now minus the frames' send (measurement) times in real time."""
        if self.lockstep:
            return t_calc - m.t_meas
        sent = [f.t_send for f in m.frames]
        return time.time() - min(sent) if sent else 0.0

    def act(self, bus: Bus, m) -> None:
        t = m.t_meas
        self.t_last = max(self.t_last, t)
        t_calc = m.t_send if self.lockstep else time.time()
        u = np.zeros(len(self.bundle.u_index))
        mode = "fallback"
        st = self.state
        x = y = None
        if st is None or abs(st[0].t_meas - t) > TIME_TOL:
            self.counters["missing_state"] += 1
        else:
            self.follow_topology(bus, st[0], t)
            self.follow_gen_trips(bus, st[0], t)
            x, y = st[0].x, st[0].y
            if self.lockstep and st[1] > t_calc:
                t_calc = st[1]          # the controller waits for its state snapshot to arrive
        now = {f.pmu_id: f for f in m.frames}
        prev_set = self.sets.get(round(max(t - self.rt.tau, 0.0), 9))
        prev = {f.pmu_id: f for f in prev_set[0].frames} if prev_set else None
        if t - self.rt.tau < -TIME_TOL:
            prev = now
        if self.age(m, t_calc) > self.max_age:
            # too old to act on (a latency spike): as if nothing had arrived
            self.counters["rejected_stale_set"] += 1
            x = y = None
            now, prev = {}, {}
        why = ""
        if self.stopped:
            why = self.stopped               # u stays zero, mode "fallback"
        else:
            try:
                info = self.rt.step(t, x, y, now, prev, self.series(t))
                u, mode = info.u, info.mode
            except MissingMeasurement as exc:
                self.counters["missing_measurement"] += 1
                why = str(exc)
                self.log.info("t=%.2f: %s", t, exc)
        self.counters[f"mode_{mode}"] += 1
        if mode != self.mode:
            note = f"t={t:.2f}: mode {self.mode} -> {mode}" + (f" ({why})" if why else "")
            self.mode = mode
            self.status(bus, "fallback" if mode == "fallback" else "degraded" if mode != "mpc" else "running",
                        note=note)
        cmd = ControlCommand(sender=self.name, seq=bus.next_seq(), t_meas=t, t_send=t_calc, area=self.name, u=u,
                             input_names=tuple(self.bundle.model.input_names), mode=mode, answers=t)
        bus.publish(bus.keys.ctrl(self.name), cmd)
        self.counters["commands"] += 1
        self.publish_estimates(bus, t_calc)

    def publish_estimates(self, bus: Bus, t_send: float) -> None:
        """The state estimates of the reporting instants not yet published, on ``est/<area>`` (the
        recorder scores them against the plant's states: summary.json's ``estimation``)."""
        dse = self.rt.dse
        if dse is None:
            return
        self.est_at = min(self.est_at, len(dse.history))
        cols, rows = estimate_table(dse, self.est_at)
        if not len(rows):
            return
        self.est_at = len(dse.history)
        bus.publish(bus.keys.est(self.name), Trace(sender=self.name, seq=bus.next_seq(), t_meas=float(rows[-1, 0]),
                                                   t_send=max(float(t_send), float(rows[-1, 0])), columns=cols,
                                                   data=rows.ravel()))

    def status(self, bus: Bus, state: str, note: str = "") -> None:
        c = dict(self.counters)
        c.update(bus.counters())
        c.update({f"rejected_{k}": v for k, v in self.rt.rejected.items()})
        c.update({f"mpc_{k}": v for k, v in self.bundle.mpc.stats.items()})
        ts = np.asarray(self.bundle.mpc.solve_times)
        if ts.size:
            c["qp_us_median"] = int(np.median(ts) * 1e6)
            c["qp_us_p99"] = int(np.percentile(ts, 99) * 1e6)
            c["qp_us_max"] = int(ts.max() * 1e6)
        publish_status(bus, self.name, self.t_last, state, c, note)

    def run(self, bus: Bus) -> int:
        last = 0.0
        while True:
            batch, self.deferred = self.deferred, []
            got = bus.recv(timeout=0.0 if batch else 0.5)
            while got is not None and len(batch) < 10_000:
                batch.append(got)
                got = bus.recv(timeout=0.0)
            if not batch and bus.gone_for("plant") > PLANT_GONE_S:
                self.log.warning("the plant has been gone for %.0f s: stopping", PLANT_GONE_S)
                self.status(bus, "stopped", note="plant gone")
                return 0
            todo = None
            for got in batch:
                kind, _key, msg, _tw = got
                if kind == "dstate":
                    self.on_state(msg, getattr(got, "inner", None))
                elif kind == "pdc":
                    self.store_set(msg)
                    if self.is_instant(msg.t_meas):
                        if todo is not None:
                            self.counters["skipped_backlog"] += 1
                        todo = msg
                elif kind == "status" and msg.sender == "plant" and msg.state == "stopped":
                    if todo is not None:
                        self.answer(bus, todo)
                    self.status(bus, "stopped")
                    time.sleep(0.2)
                    return 0
            if todo is not None:
                self.answer(bus, todo)
            if time.monotonic() - last > 1.0:
                self.status(bus, "fallback" if self.mode == "fallback" else
                            "degraded" if self.mode != "mpc" else "running")
                last = time.monotonic()


def main(ctx: RunContext, name: str, log) -> int:
    proc = ControllerProcess(ctx, name, log)
    with Bus(ctx.cfg, name, ctx.registry()) as bus:
        k = bus.keys
        # the plant's status, not the clock: a controller needs only the end of the run ("stopped"),
        # and a tick would wake it at every control instant, when the WAMS needs the CPU most
        for key in (k.dstate(name), k.pdc(name), k.status("plant")):
            bus.subscribe(key)
        bus.watch_alive()
        bus.declare_alive()
        return proc.run(bus)
