"""The WAMS process: the measurement path plant -> controllers and the command path back.

The plant's frames come in batches (one PMUBatch per area and reporting instant, a single
PMUFrame is accepted too); from there every PMU has its own link to its area's PDC, every area's state snapshot its own link to the
controller, and every controller's commands a link back to the plant (latency + seeded jitter,
loss, optional reordering: ``wams.channel.Link``). Each area's PDC (``wams.pdc.PDC``) time-aligns the
frames and releases a complete set, or a partial one flagged as such after its wait window.

``lockstep``: times are simulation times. A message sent at t arrives at t + delay; the WAMS stamps
what it forwards with that arrival time (``t_send``) instead of waiting for it, because the plant
cannot move past t_k before the commands answering t_k are back: when the plant's ClockTick k
arrives, every frame of (t_k-1, t_k] has been sent, so each set's release time is known (its last
frame's arrival, or its first frame's arrival + the wait window when frames are missing). A set of
a PMU instant between two control instants is final as soon as the plant's batch of that instant
has been handled (unless a measurement fault window is set on the area: a shifted time stamp can
move a later frame into it), so it goes out then, with the same release time, not with the tick. Ticks
are handled one at a time and each releases only the stamps up to its own time (a plant that waits
for no controller can be a tick or more ahead of the WAMS). Commands
are forwarded as Deliveries with ``t_apply`` = arrival time, or marked lost.
``realtime``: delays are real (wall-clock) waits; sets are released by the PDC against the wall clock.

Faults (``gridmpc.faults``, owner "wams"): measurement faults tamper with frames and snapshots in
transit (``wams.tamper``), network faults open fault windows on the area's links (extra latency,
loss burst, partition). In lockstep, a control instant for which an area's measurements never
reached its PDC (all frames lost, e.g. a partition) is reported to the plant as a "no data"
Delivery (origin "wams"), so the plant does not wait for a command that cannot come.
"""
from __future__ import annotations

import heapq
import math
import time
import zlib
from collections import Counter

import numpy as np

from bus_schemas import AreaState, ControlCommand, Delivery, FaultAck, MeasurementSet, SchemaError
from wams.channel import Link, LinkConfig
from wams.pdc import PDC
from plant.timing import TIME_TOL, is_instant
from wams.tamper import MeasurementFaults

from .bus import Bus
from .status import publish_status
from .context import RunContext
from ..faults import KINDS, FaultError, Targets, check_targets, from_command



def _seed(base: int, name: str) -> int:
    return (base * 1_000_003 + zlib.crc32(name.encode())) % (2**31)


class WamsProcess:
    def __init__(self, ctx: RunContext, log):
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.log = log
        w = self.cfg.wams
        seed = self.cfg.run.seed
        meas = LinkConfig(latency=w.latency_ms / 1e3, jitter=w.jitter_ms / 1e3, loss=w.loss, reorder=w.reorder)
        cl, cj, cp = w.cmd
        cmd = LinkConfig(latency=cl / 1e3, jitter=cj / 1e3, loss=cp, reorder=w.reorder)
        self.lockstep = self.cfg.run.clock == "lockstep"
        self.period = 1.0 / w.pmu_rate
        self.wait = w.wait_ms / 1e3
        self.links = {}
        self.pdc = {}
        self.area_of_pmu = {}
        for s in ctx.specs:
            ids = {c.pmu_id for c in s.pmus}
            # lockstep: receiver time is sim time, so a frame stamped in the future is recognized
            lead = self.period / 2 if self.lockstep else None
            self.pdc[s.name] = PDC(ids, wait=self.wait, period=self.period, max_lead=lead)
            for c in s.pmus:
                self.links[("pmu", c.pmu_id)] = Link(meas, seed=_seed(seed, "pmu" + c.pmu_id))
                self.area_of_pmu[c.pmu_id] = s.name
            self.links[("state", s.name)] = Link(meas, seed=_seed(seed, "state" + s.name))
            self.links[("cmd", s.name)] = Link(cmd, seed=_seed(seed, "cmd" + s.name))
        self.counters = Counter()
        self.arrivals: dict[tuple[str, float], float] = {}   # (area, stamp) -> latest frame arrival
        self.got: dict[tuple[str, float], set] = {}          # (area, stamp) -> ids received from the plant
        self.state_ok: dict[tuple[str, float], bool] = {}    # (area, t_k) -> state delivered (not lost)
        self.early: list[tuple[str, float]] = []             # (area, stamp) released before the tick
        self.expect = {s.name: {c.pmu_id for c in s.pmus} for s in ctx.specs}
        self.dt = self.cfg.run.control_period
        self.last_tick_t = -1.0
        self.later_ticks: list = []                            # ticks received while handling one
        self.queue: list = []                                  # realtime: (due wall time, order, key, msg)
        self._order = 0
        self.tamper = MeasurementFaults(seed=_seed(seed, "tamper"))
        self.targets = Targets.of(ctx)
        self.t_sim = 0.0                                       # latest measurement time seen [s]
        self.faults: list[dict] = []
        self.ingest = None                                     # C37.118 streams as the source (gridmpc.runtime.c37118_io)

    # ------------------------------------------------------------------ faults
    def on_fault(self, bus: Bus, cmd) -> None:
        """Apply a measurement or network fault (other owners' kinds are ignored)."""
        try:
            spec = from_command(cmd)
        except FaultError as exc:
            if KINDS.get(cmd.kind) is not None and KINDS[cmd.kind].owner == "wams":
                self._refuse(bus, cmd.fault_id, str(exc))
            return            # kinds nobody owns: the plant refuses them
        if spec.owner != "wams":
            return
        try:
            check_targets(spec, self.targets)
            t0 = self.t_sim if spec.t is None else spec.t
            t1 = t0 + spec.duration
            # windows cover the PMU and control instants in [t0, t1) despite rounding of k * period
            w0, w1 = t0 - TIME_TOL, t1 - TIME_TOL
            p = spec.params
            if spec.kind.startswith("pmu_"):
                self.tamper.set_window(p["area"], p["pmu"], spec.kind[4:], t0, t1, p.get("value"))
            else:
                for link in self._area_links(p["area"], p.get("path", "all")):
                    a, b = self._link_time(w0), self._link_time(w1)
                    if spec.kind == "net_latency":
                        link.set_extra_latency(p["value"] / 1e3, b, start=a)
                    elif spec.kind == "net_loss":
                        link.set_loss_burst(p["value"], b, start=a)
                    else:
                        link.set_partition(b, start=a)
        except (FaultError, ValueError) as exc:
            self._refuse(bus, spec.fault_id, str(exc))
            return
        self.counters["faults_applied"] += 1
        self.faults.append({"id": spec.fault_id, "kind": spec.kind, "from": t0, "until": t1})
        bus.publish(bus.keys.fault_ack(), FaultAck(sender="wams", seq=bus.next_seq(), t_meas=self.t_sim,
                                                   t_send=time.time(), fault_id=spec.fault_id, accepted=True,
                                                   reason=f"{spec.kind} for t in [{t0:.3f}, {t1:.3f}) s"))

    def _refuse(self, bus: Bus, fid: str, reason: str) -> None:
        self.counters["faults_refused"] += 1
        bus.publish(bus.keys.fault_ack(), FaultAck(sender="wams", seq=bus.next_seq(), t_meas=self.t_sim,
                                                   t_send=time.time(), fault_id=fid, accepted=False, reason=reason))
        self.log.warning("fault %s refused: %s", fid, reason)

    def _area_links(self, area: str, path: str) -> list[Link]:
        out = []
        if path in ("meas", "all"):
            out += [self.links[("pmu", pid)] for pid, a in self.area_of_pmu.items() if a == area]
            out.append(self.links[("state", area)])
        if path in ("cmd", "all"):
            out.append(self.links[("cmd", area)])
        return out

    def _link_time(self, t_sim: float) -> float:
        """A sim time on the links' clock (sim time in lockstep, wall time in real time)."""
        if self.lockstep:
            return t_sim
        return time.time() + (t_sim - self.t_sim) / self.cfg.run.speed

    # ------------------------------------------------------------------ links
    def _through(self, link_key, item, t_send: float):
        """Send item over a link; (arrival time, item) or None if lost. Lockstep: sim times."""
        link = self.links[link_key]
        if not link.send(item, t_send):
            self.counters[f"lost_{link_key[0]}"] += 1
            return None
        out = link.deliver(float("inf"))
        # deliver() may return several items when reordering: keep the one just sent, queue the rest
        for t_a, it in out:
            if it is item:
                return t_a
        return None

    # ------------------------------------------------------------------ lockstep handlers
    def on_frame(self, bus: Bus, f) -> None:
        area = self.area_of_pmu.get(f.pmu_id)
        if area is None or area != f.area:
            self.counters["unknown_pmu"] += 1
            return
        t0 = f.t_meas if self.lockstep else time.time()
        self.t_sim = max(self.t_sim, f.t_meas)
        if self.lockstep:
            self.got.setdefault((area, round(f.t_meas, 9)), set()).add(f.pmu_id)
        f = self.tamper.frame(f)
        if f is None:
            self.counters["frames_withheld"] += 1
            return
        t_a = self._through(("pmu", f.pmu_id), f, t0)
        if t_a is None:
            return
        if self.lockstep:
            if self.pdc[area].push(f.pmu_id, f.t_meas, (f, t_a), t_a):
                key = (area, round(f.t_meas, 9))
                self.arrivals[key] = max(self.arrivals.get(key, 0.0), t_a)
        else:
            self._later(t_a, ("frame", area), f)

    def on_state(self, bus: Bus, s: AreaState, raw: bytes | None = None) -> None:
        """``raw``: the plant's signed envelope, relayed unchanged with the (possibly tampered) copy,
        so that the controller can check the snapshot's topology against the plant's signature."""
        if s.area not in self.pdc:
            self.counters["unknown_area"] += 1
            return
        t0 = s.t_meas if self.lockstep else time.time()
        key = (s.area, round(s.t_meas, 9))
        s = self.tamper.state(s)
        if s is None:
            self.counters["states_withheld"] += 1
            if self.lockstep:
                self.state_ok[key] = False
            return
        t_a = self._through(("state", s.area), s, t0)
        if self.lockstep:
            self.state_ok[key] = t_a is not None
        if t_a is None:
            return
        if self.lockstep:
            fwd = AreaState(sender="wams", seq=bus.next_seq(), t_meas=s.t_meas, t_send=t_a, area=s.area, x=s.x,
                            layout=s.layout, y=s.y, lines_out=s.lines_out,
                            gens_out=s.gens_out)
            bus.publish(bus.keys.dstate(s.area), fwd, relay=raw)
        else:
            self._later(t_a, ("state", s.area), (s, raw))

    def on_command(self, bus: Bus, c: ControlCommand, raw: bytes | None = None) -> None:
        """``raw``: the controller's signed envelope, relayed unchanged inside the Delivery (the plant
        applies only what the area's controller signed; the WAMS adds its delay)."""
        if c.area not in self.pdc:
            self.counters["unknown_area"] += 1
            return
        t0 = c.t_send if self.lockstep else time.time()
        t_a = self._through(("cmd", c.area), c, t0)
        if self.lockstep or t_a is None:
            self._deliver(bus, c, t_a, raw)
        else:
            self._later(t_a, ("cmd", c.area), (c, raw))

    def _deliver(self, bus: Bus, c: ControlCommand, t_a, raw: bytes | None = None) -> None:
        lost = t_a is None
        d = Delivery(sender="wams", seq=bus.next_seq(), t_meas=c.t_meas, t_send=c.t_send if lost else t_a,
                     area=c.area, answers=c.answers, t_apply=c.t_send if lost else max(t_a, c.answers), lost=lost,
                     origin=c.sender, origin_seq=c.seq, u=c.u, input_names=c.input_names, mode=c.mode)
        bus.publish(bus.keys.act(c.area), d, relay=raw)

    def _window(self, t: float) -> list[float]:
        """PMU stamps of the control period ending at t (all of them up to t for the first tick)."""
        lo = self.last_tick_t
        k0 = int(math.floor(lo / self.period + 1e-6)) + 1 if lo >= 0 else 0
        k1 = int(math.floor(t / self.period + 1e-6))
        return [round(k * self.period, 9) for k in range(k0, k1 + 1)]

    def _all_in(self, t: float) -> bool:
        stamps = self._window(t)
        for area, ids in self.expect.items():
            for st in stamps:
                if not ids <= self.got.get((area, st), set()):
                    return False
            if (area, round(t, 9)) not in self.state_ok and t < self.cfg.run.duration - TIME_TOL:
                return False
        return True

    def on_tick(self, bus: Bus, tick) -> None:
        """Lockstep: the plant has sent everything up to the tick's time. Wait until it has all been
        received (messages on different keys may overtake each other), then release the PDC sets."""
        deadline = time.monotonic() + 2.0
        while not self._all_in(tick.t_meas):
            if time.monotonic() > deadline:
                self.counters["tick_incomplete"] += 1
                break
            got = bus.recv(timeout=0.05)
            if got is None:
                continue
            if got[0] == "clock":
                # a plant that does not wait (silent controllers) may be a tick ahead: the next tick
                # is handled after this one, never inside it (it would release this tick's sets
                # and move the window under it)
                self.later_ticks.append(got)
            else:
                self.dispatch(bus, got)
        self.last_tick_t = tick.t_meas
        t_poll = max([tick.t_meas] + list(self.arrivals.values())) + self.wait + TIME_TOL
        stamp_k = round(tick.t_meas, 9)
        for key in self.early:
            self.got.pop(key, None)
        self.early.clear()
        for area, pdc in self.pdc.items():
            served = False
            # only this tick's stamps: with a plant a tick ahead, later ones may be complete already
            for s in self._release(bus, area, t_poll, t_max=tick.t_meas):
                self.got.pop((area, round(s.t_meas, 9)), None)
                served |= abs(s.t_meas - tick.t_meas) < TIME_TOL
            self.got.pop((area, stamp_k), None)
            if not served and tick.phase != "stop":
                # nothing of this instant reached the area's PDC: no command can answer it
                self.state_ok.pop((area, stamp_k), None)
                self.counters["no_data"] += 1
                bus.publish(bus.keys.act(area), Delivery(
                    sender="wams", seq=bus.next_seq(), t_meas=tick.t_meas, t_send=tick.t_meas, area=area,
                    answers=tick.t_meas, t_apply=tick.t_meas, lost=True, origin="wams", origin_seq=bus.seq,
                    u=np.zeros(0), input_names=(), mode="zero"))

    def _release(self, bus: Bus, area: str, t_poll: float, t_max: float | None = None) -> list:
        """Lockstep: publish the sets of every stamp of the area's PDC due at t_poll (sim time),
        up to the stamp t_max."""
        out = self.pdc[area].poll(t_poll, t_max)
        for s in out:
            stamp = round(s.t_meas, 9)
            t_first = s.t_first if s.t_first is not None else s.t_meas
            rel = self.arrivals.pop((area, stamp), t_first) if s.complete else t_first + self.wait
            self._publish_set(bus, area, s, rel)
        return out

    def on_batch(self, bus: Bus, b) -> None:
        """The plant's frames of one area and instant. Lockstep: once every frame of a stamp between
        control instants has come from the plant (each delivered or lost), and no measurement fault
        can move a frame into it, the stamp's set is final: it goes out now rather than with the
        tick (the same set and release time, off the tick's critical path)."""
        for f in b.frames:
            self.on_frame(bus, f)
        if not self.lockstep:
            return
        area, pdc = b.area, self.pdc.get(b.area)
        if pdc is None or self.tamper.has_windows(area):
            return
        pend = pdc.pending_times()
        ids = self.expect[area]
        for t in pend:
            if self._is_instant(t) or not ids <= self.got.get((area, round(t, 9)), set()):
                return
        if pend:
            t_poll = max([pend[-1]] + list(self.arrivals.values())) + self.wait + TIME_TOL
            for s in self._release(bus, area, t_poll):
                self.early.append((area, round(s.t_meas, 9)))

    def _is_instant(self, t: float) -> bool:
        return is_instant(t, self.dt)

    def _publish_set(self, bus: Bus, area: str, s, t_release: float) -> None:
        frames = tuple(v[0] if isinstance(v, tuple) else v for v in s.frames.values())
        missing = tuple(s.missing)
        complete = s.complete
        key = (area, round(s.t_meas, 9))
        if key in self.state_ok:           # a control instant: the state snapshot is part of the set
            if not self.state_ok.pop(key):
                missing += ("STATE",)
                complete = False
        ms = MeasurementSet(sender="wams", seq=bus.next_seq(), t_meas=s.t_meas, t_send=t_release, area=area,
                            complete=complete, missing=missing, frames=frames)
        bus.publish(bus.keys.pdc(area), ms)
        self.counters["sets_complete" if s.complete else "sets_partial"] += 1

    # ------------------------------------------------------------------ realtime
    def _later(self, due_wall: float, what, msg) -> None:
        self._order += 1
        heapq.heappush(self.queue, (due_wall, self._order, what, msg))

    def pump(self, bus: Bus) -> float | None:
        """Realtime: forward everything due; return the wall time of the next due item."""
        now = time.time()
        while self.queue and self.queue[0][0] <= now:
            due, _o, (kind, area), msg = heapq.heappop(self.queue)
            if kind == "frame":
                self.pdc[area].push(msg.pmu_id, msg.t_meas, msg, due)
            elif kind == "state":
                msg, raw = msg
                bus.publish(bus.keys.dstate(area), AreaState(sender="wams", seq=bus.next_seq(), t_meas=msg.t_meas,
                                                             t_send=due, area=area, x=msg.x, layout=msg.layout,
                                                             y=msg.y, lines_out=msg.lines_out,
                                                             gens_out=msg.gens_out), relay=raw)
            elif kind == "cmd":
                msg, raw = msg
                self._deliver(bus, msg, due, raw)
        for area, pdc in self.pdc.items():
            for s in pdc.poll(now):
                self._publish_set(bus, area, s, now)
        nxt = [self.queue[0][0]] if self.queue else []
        d = [p.next_deadline() for p in self.pdc.values()]
        nxt += [x for x in d if x is not None]
        return min(nxt) if nxt else None

    # ------------------------------------------------------------------ main loop
    def run(self, bus: Bus) -> int:
        last_status = 0.0
        while True:
            timeout = 0.5
            if not self.lockstep:
                nxt = self.pump(bus)
                if nxt is not None:
                    timeout = max(0.0, min(timeout, nxt - time.time()))
            if self.ingest is not None:
                timeout = min(timeout, 0.002)                # the streams' readings are polled
                self.pump_ingest(bus)
            got = self.later_ticks.pop(0) if self.later_ticks else bus.recv(timeout=timeout)
            if got is None and bus.gone_for("plant") > 5.0:
                self.log.warning("the plant is gone: stopping")
                self.status(bus, "stopped")
                return 0
            if got is not None and self.dispatch(bus, got) == "stop":
                self.status(bus, "stopped")
                time.sleep(0.2)
                return 0
            if time.monotonic() - last_status > 1.0:
                self.status(bus, "running")
                last_status = time.monotonic()

    def pump_ingest(self, bus: Bus) -> None:
        """Readings decoded from the C37.118 streams, each forwarded as a frame from the plant."""
        from .plant_proc import frame_of

        for wall, readings in self.ingest.drain():
            for r in readings:
                try:
                    f = frame_of(r, "wams", bus.next_seq(), wall)
                except SchemaError:                  # a value no PMUFrame may carry: dropped, counted
                    self.counters["c37_rejected"] += 1
                    continue
                self.on_frame(bus, f)

    def dispatch(self, bus: Bus, got) -> str | None:
        kind, _key, msg, _tw = got
        if kind in ("pmub", "pmu") and self.ingest is not None:
            return None                                      # measurements come from the streams
        if kind == "pmub":
            self.on_batch(bus, msg)
        elif kind == "pmu":
            self.on_frame(bus, msg)
        elif kind == "state":
            self.on_state(bus, msg, getattr(got, "raw", None) if bus.auth else None)
        elif kind == "ctrl":
            self.on_command(bus, msg, getattr(got, "raw", None) if bus.auth else None)
        elif kind == "fault":
            self.on_fault(bus, msg)
        elif kind == "clock" and msg.sender == "plant":
            if self.ingest is not None and self.ingest.epoch is None:
                # the real-time plant started its clock on a whole UTC second: the streams' epoch
                self.ingest.set_epoch(round(msg.t_send - msg.t_meas / self.cfg.run.speed))
            if self.lockstep:
                self.on_tick(bus, msg)
            if msg.phase == "stop":
                return "stop"
        return None

    def status(self, bus: Bus, state: str) -> None:
        c = dict(self.counters)
        c.update(bus.counters())
        for (kind, name), link in self.links.items():
            st = link.stats()
            c[f"link_{kind}_{name}_sent"] = int(st.get("sent", 0))
            c[f"link_{kind}_{name}_dropped"] = int(st.get("dropped", 0))
        if self.ingest is not None:
            c.update(self.ingest.stats())
        for k, v in self.tamper.applied.items():
            c[f"tampered_{k}"] = v
        for area, pdc in self.pdc.items():
            for k, v in pdc.stats().items():
                if k in ("late", "future", "bad_time", "duplicate", "unknown", "stale") and v:
                    c[f"pdc_{area}_{k}"] = int(v)
        publish_status(bus, "wams", self.t_sim, state, c)


def main(ctx: RunContext, log) -> int:
    proc = WamsProcess(ctx, log)
    c37 = ctx.cfg.wams.source == "c37118"
    if c37:
        from .c37118_io import ingest_for
        proc.ingest = ingest_for(ctx).start()
        # ready (alive on the bus, so the plant may start) once every stream has sent its configuration
        if not proc.ingest.wait_connected(max(1.0, ctx.cfg.run.startup_s - 5.0)):
            log.warning("C37.118 sources not connected yet: %s", proc.ingest.stats())
    try:
        with Bus(ctx.cfg, "wams", ctx.registry()) as bus:
            k = bus.keys
            keys = (k.state_all(), k.ctrl_all(), k.clock(), k.fault())
            for key in keys if c37 else (k.pmub_all(), k.pmu_tree()) + keys:
                bus.subscribe(key)
            bus.declare_alive()
            bus.watch_alive()
            return proc.run(bus)
    finally:
        if proc.ingest is not None:
            proc.ingest.stop()
