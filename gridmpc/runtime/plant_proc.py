"""The plant process: simulator, PMUs and the clock of the run.

Every control instant t_k it publishes the PMU frames of (t_k-1, t_k] (one PMUBatch per area and
reporting instant, which the WAMS unpacks into the individual frames; in lockstep each instant's
batches go out as soon as they are read, while the plant integrates on), one AreaState per
controller, a ClockTick and, once the commands answering t_k are in (lockstep) or right away (real
time), the time-series rows for the recorder and every 10th instant its status heartbeat. Commands come back as Deliveries (from the
WAMS) and are applied from their ``t_apply`` on (zero-order hold), clipped to the input bound
(counted). A command is rejected (counted) if it does not come from its area's controller, names
other inputs, or repeats or goes back in sequence.

``lockstep``: before integrating past t_k the plant waits until every live controller's command
answering t_k has been delivered (or reported lost), at most ``timeout_s`` of wall time (counted).
``realtime``: the plant is paced to the wall clock (times ``speed``) and applies each command when it
arrives; commands applied after the next control instant are counted as late.

Silent controllers: a controller is *silent* when it is no longer present on the bus (its liveliness
token gone; with auth on also its signed presence claims, ``Bus.alive``), or (lockstep) when
it missed the control deadline (``timeout_s`` of wall time). The plant stops waiting for a silent
controller, holds its last command for ``hold_s`` of simulated time after the command's application,
then ramps its inputs linearly to zero over ``ramp_s`` (the PSSs go on alone). In lockstep, while a
controller is silent the run advances at most ``silent_speed`` simulated seconds per wall second, so
that a hung or restarting controller has wall time to come back (and always at most ``max_speed``,
if set). A silent controller rejoins when
it is present again (token and a fresh signed claim) or when it answers the current instant again (in lockstep any
command answering an instant since it went silent counts as catching up, late or not: the plant
waits for it from then on, so a controller resumed behind a plant that ran on without it catches
up). In
lockstep a command that arrives after its application time has passed is rejected as late, and one
applied later than ``RunConfig.max_cmd_age()`` after the measurements it answers is rejected as
stale (the control deadline); in real time a command answering data older than two periods is late.

Grid faults (``gridmpc.faults``, owner "plant") become simulator events at the commanded time (at
the current time if that has passed, said in the acknowledgement); the plant also refuses fault
kinds no component owns. Transitions and applied faults are announced as Status notes.
"""
from __future__ import annotations

import math
import time
from collections import Counter

import numpy as np

from bus_schemas import AreaState, ClockTick, Delivery, FaultAck, PMUBatch, Trace, layout_hash
from plant.errors import RunStopped
from plant.timing import TIME_TOL

from .bus import Bus
from .status import publish_status
from .context import RunContext
from ..driver import PlantDriver, frame_of
from .guard import ActuatorGuard
from ..faults import KINDS, FaultError, Targets, check_targets, grid_events, parse
from ..results import timeseries_table
from ..stops import exit_code, stop_note


PRESENT_AGAIN = "present again: liveliness token and a signed presence claim"


def publish_frames(bus: Bus, readings, t_send: float) -> None:
    """The readings as one PMUBatch per area and time stamp, in reading order (each frame keeps its
    own sequence number; the WAMS forwards every frame on its own link)."""
    groups: dict[tuple[str, float], list] = {}
    stamp: dict[tuple[str, float], float] = {}
    for r in readings:
        key = (r.area, round(r.t, 9))
        groups.setdefault(key, []).append(frame_of(r, "plant", bus.next_seq(), t_send))
        stamp.setdefault(key, r.t)
    for (area, _t), frames in groups.items():
        bus.publish(bus.keys.pmub(area), PMUBatch(sender="plant", seq=bus.next_seq(), t_meas=stamp[(area, _t)],
                                                  t_send=t_send, area=area, frames=tuple(frames)))


class PlantProcess:
    def __init__(self, ctx: RunContext, log):
        self.ctx = ctx
        self.cfg = ctx.cfg
        self.log = log
        self.driver = PlantDriver(ctx.ps, ctx.scenario, ctx.specs, step=self.cfg.run.step,
                                  pmu_rate=self.cfg.wams.pmu_rate, seed=self.cfg.run.seed,
                                  pmu_noise=self.cfg.run.pmu_noise)
        self.layouts = {s.name: layout_hash(s.state_names) for s in ctx.specs}
        self.counters = Counter()
        self.answered = {s.name: -1.0 for s in ctx.specs}
        self.last_seq = {s.name: -1 for s in ctx.specs}
        self.trace_at = 0
        self.cols = None
        self.targets = Targets.of(ctx)
        self.max_age = self.cfg.max_cmd_age() if self.cfg.run.clock == "lockstep" else float("inf")
        self.silent: dict[str, bool] = {a: False for a in self.answered}
        self.t_silent: dict[str, float] = {a: -math.inf for a in self.answered}   # sim time it went silent
        self.t_cmd = {a: 0.0 for a in self.answered}          # application time of the last command
        self.u_cmd = {s.name: np.zeros(len(s.input_names)) for s in ctx.specs}
        self.ramp = {a: 1.0 for a in self.answered}           # current hold/ramp factor
        self.was_alive: set[str] = set()
        self.grace = {a: -1.0 for a in self.answered}         # no waiting for a rejoined one until then
        self.answering: set[str] = set()                      # rejoined by answering, token or not
        self.pending_notes: list[str] = []
        self.auth = bool(self.cfg.bus.auth)
        r = self.cfg.run
        self.guard = ActuatorGuard(ctx.ps, ctx.specs, r.control_period, rate_limit=r.guard_rate_limit,
                                   growth=r.guard_growth, quiet_s=r.guard_quiet_s, enabled=r.guard)
        self.c37 = None                                       # C37.118 server of the PMUs (c37118_serve)
        from .c37118_io import uses_c37118
        self.c37_clock = uses_c37118(self.cfg)                # real time: start the clock on a UTC second
        self.c37_epoch: int | None = None

    def _start_on_a_second(self, bus: Bus) -> None:
        """Real time with C37.118 streams: simulation time 0 is the next whole UTC second (the
        streams' SOC = that second + simulation time, so a UTC-stamped PMU lines up with the run;
        the WAMS reads the second from the first ClockTick)."""
        t0 = math.floor(time.time()) + 1
        while time.time() < t0 - 0.002:
            self.drain(bus, timeout=min(0.05, max(0.0, t0 - time.time() - 0.002)))
        while time.time() < t0:
            pass
        self.c37_epoch = t0
        if self.c37 is not None:
            self.c37.enc.set_epoch(t0)

    def _frames(self, bus: Bus, readings, t_send: float) -> None:
        if self.c37 is not None and readings:
            self.c37.publish_readings(readings)
        publish_frames(bus, readings, t_send)

    # ------------------------------------------------------------------ messages
    def on_delivery(self, d: Delivery, cmd=None) -> None:
        """``cmd``: the controller's own ControlCommand relayed inside the Delivery, its signature
        verified by the bus (auth on). Then the Delivery must carry it and agree with it: the WAMS
        adds only the delay (``t_apply``) or the loss, so neither a forger nor the WAMS can make
        the plant apply what the area's controller did not sign (``rejected_unsigned``,
        ``rejected_relay``)."""
        spec = self.driver.specs.get(d.area)
        if spec is None:
            self.counters["rejected_area"] += 1
            return
        if d.lost and d.origin == "wams" and d.sender == "wams":
            # no measurements reached the area's controller for this instant
            self.answered[d.area] = max(self.answered[d.area], d.answers)
            self.counters["no_data"] += 1
            return
        if self.auth:
            if cmd is None:
                self.counters["rejected_unsigned"] += 1
                return
            if (cmd.sender != d.origin or cmd.seq != d.origin_seq or cmd.area != d.area
                    or cmd.answers != d.answers or cmd.t_meas != d.t_meas
                    or (not d.lost and (cmd.mode != d.mode or tuple(cmd.input_names) != tuple(d.input_names)
                                        or not np.array_equal(cmd.u, d.u)))):
                self.counters["rejected_relay"] += 1
                self.log.warning("delivery for %s does not carry what %s signed: rejected", d.area, cmd.sender)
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
        lockstep = self.cfg.run.clock == "lockstep"
        t_now = self.driver.sim.t
        dt = self.cfg.run.control_period
        t_apply = d.t_apply if lockstep else t_now
        if t_apply - d.answers > self.max_age:
            self.counters["rejected_stale"] += 1   # computed from data too old to act on
            return
        if lockstep and t_apply < t_now - TIME_TOL:
            self.counters["rejected_late"] += 1
            if self.silent[d.area] and d.answers >= self.t_silent[d.area] - TIME_TOL:
                # it answers an instant since it went silent: wait for it again, so that it can
                # catch up with a plant that ran on without it
                self._rejoin(d.area, t_now, "caught up")
            return
        if not lockstep and d.answers < t_now - 2 * dt - TIME_TOL:
            self.counters["rejected_late"] += 1    # computed from data older than two periods
            return
        if not lockstep and t_apply > d.answers + dt + TIME_TOL:
            self.counters["late"] += 1
        if self.silent[d.area] and d.answers >= t_now - TIME_TOL - (0 if lockstep else dt):
            self._rejoin(d.area, t_now, "answers on time")
        elif lockstep and self.silent[d.area] and d.answers >= self.t_silent[d.area] - TIME_TOL:
            # behind, but in time for its application: it keeps up again, so wait for it
            self._rejoin(d.area, t_now, "caught up")
        before = self.driver.clipped
        u = np.asarray(d.u, float)
        if np.any(np.abs(u) > spec.u_max + 1e-12):
            self.counters["clipped"] += 1
        u = np.clip(u, -spec.u_max, spec.u_max)
        self.driver.schedule(d.area, t_apply, self.guard.admit(d.area, t_apply, d.answers, u))
        self.counters["clipped"] += self.driver.clipped - before
        self.counters["applied"] += 1
        self.t_cmd[d.area] = max(self.t_cmd[d.area], t_apply)
        self.u_cmd[d.area] = u
        self.ramp[d.area] = 1.0
        self._guard_notes()

    # ------------------------------------------------------------------ silent controllers
    def _note(self, text: str) -> None:
        self.log.warning(text)
        self.pending_notes.append(text)

    def _rejoin(self, area: str, t: float, why: str) -> None:
        if why != PRESENT_AGAIN:
            # it answers: wait for it again even if its token has not reached us (after a session
            # drop Zenoh may restore the links to the WAMS before the one to the plant)
            self.answering.add(area)
        if self.silent[area]:
            self.silent[area] = False
            self.counters["rejoined"] += 1
            self._note(f"t={t:.2f}: {area} rejoined ({why})")

    def _silence(self, area: str, t: float, why: str) -> None:
        self.answering.discard(area)
        if not self.silent[area]:
            self.silent[area] = True
            self.t_silent[area] = t
            self.counters["silent"] += 1
            self._note(f"t={t:.2f}: {area} silent ({why}); holding its last command")

    def watch_liveliness(self, bus: Bus, t: float) -> None:
        alive = {a for a in self.answered if a in bus.alive}
        for a in self.was_alive - alive:
            self._silence(a, t, "gone from the bus: liveliness token or signed presence lost")
        for a in alive - self.was_alive:
            # a (re)started controller may miss the instant it joins at: wait for it from the next one
            self.grace[a] = t + self.cfg.run.control_period
            if self.silent[a]:
                self._rejoin(a, t, PRESENT_AGAIN)
        self.was_alive = alive

    def hold_and_ramp(self, t: float) -> None:
        """Inputs of controllers without a recent command: hold, then a linear ramp to zero."""
        hold, ramp = self.cfg.run.hold_s, self.cfg.run.ramp_s
        for a in self.answered:
            gap = t - self.t_cmd[a]
            if gap <= hold + TIME_TOL or self.ramp[a] == 0.0:
                continue
            f = max(0.0, 1.0 - (gap - hold) / ramp) if ramp > 0 else 0.0
            if f < self.ramp[a]:
                if self.ramp[a] == 1.0:
                    self.counters["ramps"] += 1
                    self._note(f"t={t:.2f}: no command from {a} for {gap:.2f} s: ramping its inputs to zero")
                self.ramp[a] = f
                self.driver.schedule(a, t, self.guard.apply(a, self.u_cmd[a] * f))
                if f == 0.0:
                    self._note(f"t={t:.2f}: inputs of {a} at zero")

    # ------------------------------------------------------------------ faults
    def on_fault(self, bus: Bus, cmd) -> None:
        t_now = self.driver.sim.t
        try:
            spec = parse(cmd.kind, dict(cmd.params), cmd.t_apply, cmd.fault_id)
        except FaultError as exc:
            if cmd.kind in KINDS:          # bad parameters: the owner answers, unless it is us
                if KINDS[cmd.kind].owner != "plant":
                    return
            self._fault_ack(bus, cmd.fault_id, False, str(exc))
            return
        if spec.owner != "plant":
            return
        try:
            check_targets(spec, self.targets)
            t = t_now if spec.t is None or spec.t < t_now else spec.t
            events = grid_events(spec, t)
            for ev in events:
                self.driver.sim.add_event(ev)
        except Exception as exc:  # noqa: BLE001 - any refusal goes back to the injector
            self._fault_ack(bus, spec.fault_id, False, str(exc))
            return
        late = "" if spec.t is None or spec.t >= t_now else f" (late: asked for t={spec.t:.3f})"
        self.counters["faults_applied"] += 1
        self._fault_ack(bus, spec.fault_id, True, "; ".join(e.describe() for e in events) + late)

    def on_operator(self, bus: Bus, cmd, signer: str | None) -> None:
        """An OperatorCommand (``gridmpc rearm``): re-arm an area's guard now. Acted on only with
        message authentication on and the operator's own signature (the bus has checked it; a
        forger's is dropped there and counted); anything else is refused, with the reason, in a
        FaultAck of its ``command_id`` (``rejected_operator``)."""
        t = self.driver.sim.t
        why = ""
        if not self.auth:
            why = "re-arming over the bus needs message authentication (bus auth = true)"
        elif signer != "operator":
            why = f"signed by {signer!r}, not by the operator"
        elif cmd.area not in self.u_cmd:
            why = f"{cmd.area!r} is not an area of this run ({', '.join(self.u_cmd)})"
        elif not self.guard.rearm(cmd.area, None, t, why="operator command" + (f" ({cmd.reason})" if cmd.reason else "")):
            why = f"the guard of {cmd.area} has nothing tripped" if self.guard.enabled else "the guard is off"
        if why:
            self.counters["rejected_operator"] += 1
            self.log.warning("operator command %s refused: %s", cmd.command_id, why)
            self._fault_ack(bus, cmd.command_id, False, why, count=False)
            return
        self.counters["operator_rearms"] += 1
        a = cmd.area
        self.driver.schedule(a, t, self.guard.apply(a, self.u_cmd[a] * self.ramp[a]))
        self._guard_notes()
        self._fault_ack(bus, cmd.command_id, True, f"{a} re-armed at t={t:.2f}", count=False)

    def _fault_ack(self, bus: Bus, fid: str, ok: bool, reason: str, count: bool = True) -> None:
        if not ok and count:
            self.counters["faults_refused"] += 1
            self.log.warning("fault %s refused: %s", fid, reason)
        bus.publish(bus.keys.fault_ack(), FaultAck(sender="plant", seq=bus.next_seq(), t_meas=self.driver.sim.t,
                                                   t_send=time.time(), fault_id=fid, accepted=ok, reason=reason))

    def drain(self, bus: Bus, timeout: float = 0.0) -> None:
        while True:
            got = bus.recv(timeout=timeout)
            if got is None:
                return
            kind, _key, msg, _tw = got
            if kind == "act":
                self.on_delivery(msg, getattr(got, "inner", None))
            elif kind == "fault":
                self.on_fault(bus, msg)
            elif kind == "op":
                self.on_operator(bus, msg, getattr(got, "signer", None))
            timeout = 0.0

    # ------------------------------------------------------------------ publishing
    def publish_instant(self, bus: Bus, t: float, k: int, readings, stop: bool) -> None:
        keys = bus.keys
        t_send = t if self.cfg.run.clock == "lockstep" else time.time()
        self._frames(bus, readings, t_send)
        if not stop:
            lines_out = self.driver.line_ids(self.driver.model_lines_out())
            gens_out = self.driver.gen_ids(self.driver.gens_out())
            for s in self.ctx.specs:
                x, y = self.driver.area_state(s.name)
                bus.publish(keys.state(s.name), AreaState(sender="plant", seq=bus.next_seq(), t_meas=t, t_send=t_send,
                                                          area=s.name, x=x, layout=self.layouts[s.name], y=y,
                                                          lines_out=lines_out, gens_out=gens_out))
        bus.publish(keys.clock(), ClockTick(sender="plant", seq=bus.next_seq(), t_meas=t, t_send=t_send, k=k,
                                            period=self.cfg.run.control_period, phase="stop" if stop else "tick"))
        if stop:
            self.publish_trace(bus, t, t_send)
        # otherwise the rows for the recorder go out once the commands are in (run()): off the path
        # tick -> WAMS -> controllers -> WAMS -> plant, which they would slow down on a busy machine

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

    def flush_notes(self, bus: Bus) -> None:
        while self.pending_notes:
            self.status(bus, "degraded" if any(self.silent.values()) else "running", note=self.pending_notes.pop(0))

    def status(self, bus: Bus, state: str, note: str = "") -> None:
        c = dict(self.counters)
        c.update(bus.counters())
        c["applied_inputs"] = self.driver.applied
        c.update(self.guard.counters())
        if self.c37 is not None:
            c.update({f"c37serve_{k}": v for k, v in self.c37.counters.items()})
        if self.c37_epoch is not None:
            c["c37118_epoch"] = self.c37_epoch
        publish_status(bus, "plant", self.driver.sim.t, state, c, note)

    # ------------------------------------------------------------------ main loop
    def run(self, bus: Bus) -> int:
        cfg = self.cfg
        dt = cfg.run.control_period
        T = cfg.run.duration
        n = int(round(T / dt))
        lockstep = cfg.run.clock == "lockstep"
        expected = set(self.answered)
        self.was_alive = {a for a in expected if a in bus.alive}
        if not lockstep and self.c37_clock:
            self._start_on_a_second(bus)
        wall0 = time.monotonic()
        t_pace = wall0
        for k in range(n + 1):
            t = min(k * dt, T)
            try:
                if lockstep:
                    readings = self._advance_lockstep(bus, t)
                else:
                    readings = self._advance_realtime(bus, t, wall0)
            except RunStopped as exc:
                return self.stopped_by_grid(bus, k, exc)
            stop = k == n
            if stop:
                self.driver.sim.finish()
            self.publish_instant(bus, t, k, readings, stop)
            if stop:
                self.status(bus, "stopped")
                break
            if lockstep:
                deadline = time.monotonic() + cfg.run.timeout_s
                while True:
                    self.watch_liveliness(bus, t)
                    present = bus.alive
                    live = {a for a in expected if (a in present or a in self.answering) and not self.silent[a]
                            and t > self.grace[a] + TIME_TOL}
                    if all(self.answered[a] >= t - TIME_TOL for a in live):
                        break
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.counters["timeouts"] += 1
                        for a in sorted(a for a in live if self.answered[a] < t - TIME_TOL):
                            self._silence(a, t, f"no command within the {cfg.run.timeout_s:g} s deadline")
                        break
                    self.drain(bus, timeout=min(left, 0.05))
                # pace: while a controller is silent (so that a stopped or restarting one has wall
                # time to come back before the run is over), and always with max_speed
                speeds = [v for v in (cfg.run.silent_speed if any(self.silent.values()) else 0.0,
                                      cfg.run.max_speed) if v > 0]
                if speeds:
                    wait = t_pace + dt / min(speeds) - time.monotonic()
                    while wait > 0:
                        self.drain(bus, timeout=min(wait, 0.05))
                        wait = t_pace + dt / min(speeds) - time.monotonic()
                t_pace = time.monotonic()
            else:
                self.drain(bus)
                self.watch_liveliness(bus, t)
            self.publish_trace(bus, t, t if lockstep else time.time())
            if k % 10 == 0:
                self.status(bus, "degraded" if any(self.silent.values()) else "running")
            self.hold_and_ramp(t)
            self.watch_actuators(t)
            self.flush_notes(bus)
        return 0

    def stopped_by_grid(self, bus: Bus, k: int, stop: RunStopped) -> int:
        """The simulator stopped the run before its end (a loss of synchronism...): the reason as the
        plant's last Status note (the recorder puts it in summary.json, :mod:`gridmpc.stops`), then a
        stop tick at the stop's time, which ends the WAMS, the controllers and the recorder as the
        end of the run does, with the record up to the stop. Returns the exit code (7 or 8)."""
        self.log.warning("%s", stop)
        self.status(bus, "stopped", note=stop_note(stop))
        self.publish_instant(bus, float(self.driver.sim.t), k, [], stop=True)
        return exit_code(stop)

    def watch_actuators(self, t: float) -> None:
        """The do-no-harm guard at a control instant (``gridmpc.runtime.guard``): energy at each unit, ramps
        and lock-outs of tripped inputs, re-arming."""
        d = self.driver
        omega = d.ps.view(d.sim.x, "mac")[1]
        applied = {a: d.u[s.input_index] for a, s in d.specs.items()}
        for a in self.guard.observe(t, omega, applied):
            d.schedule(a, t, self.guard.apply(a, self.u_cmd[a] * self.ramp[a]))
        self._guard_notes()

    def _guard_notes(self) -> None:
        while self.guard.notes:
            self.counters["guard_notes"] += 1
            self._note(self.guard.notes.pop(0))

    def _advance_lockstep(self, bus: Bus, t_end: float):
        """Advance to t_end one PMU interval at a time, publishing each instant's frames as soon as
        they are read, so that the WAMS handles them while the plant integrates on (the same
        integration steps and input switches as one ``advance(t_end)``). Returns the readings of
        t_end, to go out with the rest of the control instant."""
        d = self.driver
        t_send = t_end
        while True:
            t_next = d.next_reading_time
            if t_next >= t_end - TIME_TOL:
                return d.advance(t_end)
            self._frames(bus, d.advance(t_next), t_send)

    def _advance_realtime(self, bus: Bus, t_end: float, wall0: float):
        """Advance to t_end in PMU intervals paced by the wall clock, applying commands as they come."""
        readings = []
        speed = self.cfg.run.speed
        d = self.driver
        while d.sim.t < t_end - TIME_TOL:
            t_next = min(t_end, d.sim.t + d.pmu_dt)
            readings.extend(d.advance(t_next))
            # frames go out as they are measured
            self._frames(bus, readings, time.time())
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
    if cfg.wams.c37118_serve:
        from .c37118_io import server_for
        try:
            proc.c37 = server_for(ctx).start()
        except (OSError, ValueError) as exc:
            log.error("cannot serve C37.118 on %s: %s", cfg.wams.c37118_serve, exc)
            return 2
    try:
        return _main(proc, ctx, log)
    finally:
        if proc.c37 is not None:
            proc.c37.close()


def _main(proc: PlantProcess, ctx: RunContext, log) -> int:
    cfg = ctx.cfg
    with Bus(cfg, "plant", ctx.registry()) as bus:
        bus.subscribe(bus.keys.act_all())
        bus.subscribe(bus.keys.fault())
        bus.subscribe(bus.keys.op())
        bus.declare_alive()
        bus.watch_alive()
        others = set(cfg.processes()) - {"plant"}
        if cfg.run.supervised:
            others.add("launcher")   # it injects the scenario's fault schedule before the start
        end = time.monotonic() + cfg.run.startup_s
        while not others <= bus.alive and time.monotonic() < end:
            proc.drain(bus, timeout=0.05)      # the launcher's fault schedule arrives meanwhile
        if not others <= bus.alive:
            log.error("processes %s did not join within %.0f s", sorted(others - bus.alive), cfg.run.startup_s)
            proc.status(bus, "stopped", note="startup timeout")
            return 3
        time.sleep(0.2)  # let the subscribers' declarations propagate
        rc = proc.run(bus)
        time.sleep(0.2)
        return rc
