"""``gridmpc launch``: the plant, the WAMS, one controller per area and the recorder as separate OS
processes on loopback, supervised until the run ends.

The launcher writes ``run.toml`` (the one configuration every process reads) into the output folder,
gives every process a free loopback port (Zenoh peer mode, multicast scouting off, a full mesh of
explicit endpoints: no router), starts each child in its own process group with its log in
``logs/<process>.log``, shows a progress bar from the plant's heartbeats, and shuts everything down:
on success when the plant and the recorder have finished, on a crashed plant, WAMS or recorder, on
a timeout and on Ctrl-C (SIGTERM to each group, SIGKILL after a grace period), so no orphan is left
behind. A controller that dies does not stop the run: the plant holds, then ramps its inputs to zero.

Faults: the scenario's ``[[inject]]`` schedule is published to its owners (plant, WAMS) before the
plant starts (the plant waits for the launcher's liveliness token); refusals stop the launch with
the reasons. Process faults (``proc_kill``, ``proc_hang``, ``proc_restart``, from the schedule or
from ``gridmpc inject``) are applied by the launcher's supervisor at the simulation time of the
plant's clock ticks, and announced as Status notes of process "launcher".
"""
from __future__ import annotations

import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from plant.timing import TIME_TOL

from .runconfig import LAUNCHER_PID_ENV, RunConfig
from ..stops import STOP_CODES

GRACE_S = 5.0


def free_ports(n: int) -> list[int]:
    socks, ports = [], []
    try:
        for _ in range(n):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
            ports.append(s.getsockname()[1])
    finally:
        for s in socks:
            s.close()
    return ports


def prepare(cfg: RunConfig) -> Path:
    """Assign run id and endpoints, write run.toml; returns its path."""
    if cfg.run.id == "run":
        cfg.run.id = "r" + secrets.token_hex(4)
    names = cfg.processes() + ["launcher"]
    if cfg.bus.mode == "peer" and not cfg.bus.endpoints:
        proto = "tls" if cfg.bus.tls else "tcp"
        cfg.bus.endpoints = {n: f"{proto}/127.0.0.1:{p}" for n, p in zip(names, free_ports(len(names)))}
    from .c37118_io import prepare_config

    prepare_config(cfg)          # C37.118 streams: epoch and PMU IDCODEs into run.toml (refused before any write)
    out = Path(cfg.run.out)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    if cfg.bus.auth and not cfg.bus.keys_dir and not cfg.bus.key_file:
        # fresh key material for every run: one key file per process, readable by the owner only
        from bus_schemas.auth import generate_keyrings, write_keyrings

        keys = out / "keys"
        write_keyrings(generate_keyrings(cfg.principals()), keys)
        cfg.bus.keys_dir = str(keys.resolve())
    if cfg.bus.tls and not cfg.bus.tls_dir:
        # a fresh CA and a certificate per process for every run (the CA's key is deleted once they are signed)
        from .tls import make_certs

        cfg.bus.tls_dir = str(make_certs(out / "tls", cfg.principals()).resolve())
    cfg.validate()
    path = out / "run.toml"
    cfg.write(path)
    return path


def command(proc: str, cfg_path: Path, port: int | None = None) -> list[str]:
    base = [sys.executable, "-m", "gridmpc.cli"]
    if proc == "dashboard":     # the live view: a listener, nobody waits for it
        return base + ["dashboard", "--config", str(cfg_path), "--port", str(port)]
    if proc in ("plant", "wams", "recorder"):
        return base + [proc, "--config", str(cfg_path)]
    return base + ["area", "--area", proc, "--config", str(cfg_path)]


class Supervisor:
    """Starts, watches and stops the children."""

    def __init__(self, cfg: RunConfig, cfg_path: Path):
        self.cfg = cfg
        self.cfg_path = cfg_path
        self.children: dict[str, subprocess.Popen] = {}
        self.logs = {}
        self.starts: dict[str, int] = {}
        self.terminated: set[str] = set()   # still running when the launcher stopped everything
        self.dashboard_port: int | None = None

    def start(self, name: str) -> subprocess.Popen:
        if name in self.logs and not self.logs[name].closed:
            self.logs[name].close()
        log = open(Path(self.cfg.run.out) / "logs" / f"{name}.log", "ab")
        self.logs[name] = log
        env = dict(os.environ, PYTHONUNBUFFERED="1", **{LAUNCHER_PID_ENV: str(os.getpid())})
        p = subprocess.Popen(command(name, self.cfg_path, self.dashboard_port), stdout=log, stderr=subprocess.STDOUT,
                             start_new_session=True, env=env)
        self.children[name] = p
        self.starts[name] = self.starts.get(name, 0) + 1
        return p

    def exited(self) -> dict[str, int]:
        """Children whose last start has ended, with their exit codes."""
        return {n: p.poll() for n, p in self.children.items() if p.poll() is not None}

    def error_line(self, name: str) -> str:
        """The reason a child gave for exiting: its last ``error: ...`` line, else the last line of
        its log (a traceback's exception), else ''."""
        try:
            lines = (Path(self.cfg.run.out) / "logs" / f"{name}.log").read_text(errors="replace").splitlines()
        except OSError:
            return ""
        lines = [ln.strip() for ln in lines if ln.strip()]
        errs = [ln for ln in lines if ln.startswith("error: ")]
        return (errs or lines or [""])[-1]

    def start_all(self) -> None:
        for name in self.cfg.processes():
            self.start(name)

    def stop_all(self) -> None:
        for name, p in self.children.items():
            if p.poll() is None:
                self.terminated.add(name)
                for sig in (signal.SIGCONT, signal.SIGTERM):   # a stopped child cannot handle SIGTERM
                    try:
                        os.killpg(p.pid, sig)
                    except ProcessLookupError:
                        pass
        end = time.monotonic() + GRACE_S
        for p in self.children.values():
            try:
                p.wait(timeout=max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()
        for f in self.logs.values():
            f.close()

    def send_signal(self, name: str, sig) -> None:
        p = self.children.get(name)
        if p is not None and p.poll() is None:
            try:
                os.killpg(p.pid, sig)
            except ProcessLookupError:
                pass

    def kill(self, name: str, sig=signal.SIGKILL) -> None:
        p = self.children.get(name)
        if p is not None and p.poll() is None:
            self.send_signal(name, sig)
            try:
                p.wait(timeout=GRACE_S)
            except subprocess.TimeoutExpired:
                pass

    def restart(self, name: str) -> subprocess.Popen:
        """Kill ``name`` if it is running, and start it again (its log goes on in the same file)."""
        self.kill(name)
        return self.start(name)


class ChildExit(Exception):
    """A child ended while the run was starting, or with exit code 2 (its input was refused)."""

    def __init__(self, sup: Supervisor, names=None):
        codes = sup.exited()
        self.names = sorted(names if names is not None else codes)
        self.lines = [f"{n} exited with code {codes[n]}: {sup.error_line(n) or 'no output'}" for n in self.names]
        super().__init__("; ".join(self.lines))


class Supervision:
    """The launcher's own bus participant: progress bar, the scenario's fault schedule, and the
    process faults (kill, hang, restart), applied at the simulation times of the plant's ticks."""

    def __init__(self, cfg: RunConfig, sup: Supervisor, progress: bool):
        from .bus import Bus

        self.cfg = cfg
        self.sup = sup
        self.bus = Bus(cfg, "launcher")
        k = self.bus.keys
        for key in (k.status("plant"), k.status("recorder"), k.clock(), k.fault(), k.fault_ack()):
            self.bus.subscribe(key)
        self.bus.watch_alive()
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(total=cfg.run.duration, unit="sim-s", desc=f"{cfg.run.scheme} {cfg.run.clock}",
                            leave=True, bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}]")
        self.t = 0.0
        self.pending: list = []            # process faults (FaultSpec) not yet due
        self.resume: dict[str, float] = {}  # hung process -> sim time to continue it
        self.acks: dict[str, list] = {}
        self.expected_exit: set[str] = set()
        self.notes: list[str] = []
        self.record_problems: list[str] = []   # the recorder's write errors (Status notes)

    # ------------------------------------------------------------------ schedule
    def inject_schedule(self, specs, timeout: float = 20.0) -> list[str]:
        """Publish the scenario's faults (grid, measurement, network) to their owners and keep the
        process faults; returns the refusals (empty when every fault was accepted)."""
        problems = []
        bus = self.bus
        owners = {"plant", "wams", "recorder"}   # the recorder lists every fault it sees
        end = time.monotonic() + self.cfg.run.startup_s
        while not owners <= bus.alive:
            gone = [n for n in self.sup.exited() if n != "dashboard"]   # the live view cannot stop a run
            if gone:
                raise ChildExit(self.sup, gone)
            if time.monotonic() > end:
                return [f"{sorted(owners - bus.alive)} did not join within {self.cfg.run.startup_s:g} s"]
            time.sleep(0.02)
        time.sleep(0.3)   # let their subscriptions propagate
        sent = []
        for spec in specs:
            if spec.owner == "supervisor":
                why = self._check_process(spec)
                if why:
                    problems.append(f"{spec.fault_id} {spec.describe()}: {why}")
                    continue
                self.pending.append(spec)
            # every fault goes on the bus, so the recorder lists it; the launcher answers its own
            bus.publish(bus.keys.fault(), spec.command(bus.next_seq(), time.time(), sender="launcher"))
            if spec.owner == "supervisor":
                self._ack(spec.fault_id, True, f"{spec.kind} {spec.params['process']} at t={spec.t:g}")
                continue
            sent.append(spec)
        end = time.monotonic() + timeout
        while time.monotonic() < end and not all(s.fault_id in self.acks for s in sent):
            self.poll(0.05)
        for s in sent:
            acks = self.acks.get(s.fault_id)
            if not acks:
                problems.append(f"{s.fault_id} {s.describe()}: no answer from {s.owner}")
            elif not any(ok for _, ok, _ in acks):
                problems.append(f"{s.fault_id} {s.describe()}: refused by {acks[0][0]}: {acks[0][2]}")
        self.pending.sort(key=lambda s: s.t or 0.0)
        return problems

    def _check_process(self, spec) -> str:
        name = spec.params["process"]
        if name not in self.cfg.controllers():
            return f"{name!r} is not a controller of this run (controllers: {', '.join(self.cfg.controllers()) or 'none'})"
        if spec.t is not None and spec.t > self.cfg.run.duration:
            return f"t={spec.t:g} s is after the end of the run"
        return ""

    def start(self) -> None:
        """Tell the plant the schedule is in place (it waits for this token before its first step)."""
        self.bus.declare_alive()

    # ------------------------------------------------------------------ events
    def poll(self, timeout: float = 0.0) -> None:
        got = self.bus.recv(timeout=timeout)
        while got is not None:
            kind, _key, msg, _tw = got
            if kind == "status" and msg.process == "recorder":
                if msg.note and msg.note not in self.record_problems:
                    # a write error of the record: on the console at once (its log may be on the full disk)
                    self.record_problems.append(msg.note)
                    print(f"launch: recorder: {msg.note}", file=sys.stderr)
            elif kind == "status":
                self.t = max(self.t, msg.t_meas)
                if self.bar is not None:
                    self.bar.n = min(self.bar.total, msg.t_meas)
                    self.bar.refresh()
            elif kind == "clock" and msg.sender == "plant":
                self.t = max(self.t, msg.t_meas)
                self.due()
            elif kind == "fault_ack":
                self.acks.setdefault(msg.fault_id, []).append((msg.sender, msg.accepted, msg.reason))
                if not msg.accepted:
                    print(f"launch: fault {msg.fault_id} refused by {msg.sender}: {msg.reason}", file=sys.stderr)
            elif kind == "fault" and msg.sender != "launcher":
                self.on_fault(msg)
            got = self.bus.recv(timeout=0.0)

    def on_fault(self, cmd) -> None:
        """A process fault sent by ``gridmpc inject``."""
        from ..faults import FaultError, from_command

        from ..faults import KINDS

        try:
            spec = from_command(cmd)
        except FaultError as exc:
            if KINDS.get(cmd.kind) is not None and KINDS[cmd.kind].owner == "supervisor":
                self._ack(cmd.fault_id, False, str(exc))
            return
        if spec.owner != "supervisor":
            return
        why = self._check_process(spec)
        self._ack(spec.fault_id, not why, why or f"{spec.kind} {spec.params['process']} at "
                                              f"t={'now' if spec.t is None else f'{spec.t:g}'}")
        if not why:
            self.pending.append(spec)
            self.pending.sort(key=lambda s: s.t if s.t is not None else -1.0)
            self.due()

    def _ack(self, fid: str, ok: bool, reason: str) -> None:
        from bus_schemas import FaultAck

        self.bus.publish(self.bus.keys.fault_ack(), FaultAck(sender="launcher", seq=self.bus.next_seq(), t_meas=self.t,
                                                             t_send=time.time(), fault_id=fid, accepted=ok,
                                                             reason=reason))

    def note(self, text: str) -> None:
        from .status import publish_status

        self.notes.append(text)
        publish_status(self.bus, "launcher", self.t, "running", note=text)

    def due(self) -> None:
        """Apply the process faults whose time has come, and continue hung processes."""
        for name, t_resume in list(self.resume.items()):
            if self.t >= t_resume - TIME_TOL:
                self.sup.send_signal(name, signal.SIGCONT)
                del self.resume[name]
                self.note(f"t={self.t:.2f}: continued {name}")
        while self.pending and (self.pending[0].t is None or self.pending[0].t <= self.t + TIME_TOL):
            spec = self.pending.pop(0)
            name = spec.params["process"]
            if spec.kind == "proc_kill":
                self.expected_exit.add(name)
                self.sup.kill(name)
                self.note(f"t={self.t:.2f}: killed {name} ({spec.fault_id})")
            elif spec.kind == "proc_hang":
                self.sup.send_signal(name, signal.SIGSTOP)
                self.resume[name] = self.t + spec.params["duration"]
                self.note(f"t={self.t:.2f}: stopped {name} for {spec.params['duration']:g} s ({spec.fault_id})")
            else:
                self.expected_exit.add(name)
                self.sup.restart(name)
                self.expected_exit.discard(name)
                self.note(f"t={self.t:.2f}: restarted {name} ({spec.fault_id})")

    def close(self) -> None:
        for name in list(self.resume):
            self.sup.send_signal(name, signal.SIGCONT)
        if self.bar is not None:
            self.bar.close()
        self.bus.close()


def launch(cfg: RunConfig, progress: bool = True, wall_limit: float | None = None,
           dashboard: int | None = None, dashboard_wait: float = 0.0) -> int:
    """Run the distributed system; returns 0 on success, 5 when the run completed degraded (a
    controller was lost: it died and was not running at the end), 6 when it completed but the record
    is incomplete (a write error: full disk, permissions), 3 on a timeout, 2 when the plant, WAMS or
    recorder failed, 4 when the scenario's fault schedule was refused, 7 or 8 when the plant stopped
    the run before its end (a loss of synchronism or an island that cannot be simulated; a failed
    network solution: :mod:`gridmpc.stops`; the record up to the stop is complete). ``dashboard``: a port on
    127.0.0.1 to serve the live operator view on (:mod:`gridmpc.runtime.dashboard`, a child like the
    others, stopped at the end); ``dashboard_wait``: seconds to wait before the first step for a
    page to be connected to it (0: none)."""
    from plant.scenario import load_scenario

    from .context import check_run
    from ..faults import schedule_from
    from ..results import check_out_dir

    # everything a child would refuse at its start is refused here, before anything is written
    check_out_dir(cfg.run.out)
    check_run(cfg)
    sc = load_scenario(cfg.run.scenario)
    specs = schedule_from(sc.inject, f"{sc.name} inject")
    cfg.run.supervised = True
    cfg_path = prepare(cfg)
    sup = Supervisor(cfg, cfg_path)
    rc = 1
    sv = None
    try:
        sup.start_all()
        if dashboard is not None:      # the live view (gridmpc dashboard): started, never waited for
            sup.dashboard_port = int(dashboard)
            sup.start("dashboard")
        sv = Supervision(cfg, sup, progress)
        problems = sv.inject_schedule(specs)
        if problems:
            for p in problems:
                print(f"launch: fault schedule: {p}", file=sys.stderr)
            return 4
        if dashboard is not None:
            _wait_for_dashboard(sup, int(dashboard), cfg.run.startup_s, dashboard_wait)
        sv.start()
        limit = wall_limit or (cfg.run.startup_s + 60 + cfg.run.duration * (30.0 if cfg.run.clock == "lockstep"
                                                                            else 2.0 / cfg.run.speed))
        t_end = time.monotonic() + limit
        reported = set()
        while True:
            sv.poll(0.1)
            plant = sup.children["plant"].poll()
            rec = sup.children["recorder"].poll()
            exited = sup.exited()
            # a core process that fails ends the run; any process whose input was refused (exit 2) too
            # (the plant's exit 7 or 8 is the grid's stop of the run: the others end on its stop tick)
            plant_stop = plant in STOP_CODES
            bad = [n for n, c in exited.items() if c != 0 and (n in ("plant", "wams", "recorder")
                                                              or (c == 2 and n not in sv.expected_exit))
                   and n != "dashboard" and not (n == "plant" and plant_stop)]
            if bad:
                raise ChildExit(sup, bad)
            if "dashboard" in exited and "dashboard" not in reported:
                reported.add("dashboard")
                print(f"launch: the dashboard exited with code {exited['dashboard']}: "
                      f"{sup.error_line('dashboard') or 'no output'}; the run goes on", file=sys.stderr)
            for n in cfg.controllers():
                code = sup.children[n].poll()
                if code not in (None, 0) and n not in sv.expected_exit and (n, sup.starts[n]) not in reported:
                    reported.add((n, sup.starts[n]))
                    print(f"launch: controller {n} exited with code {code}; the plant holds and then ramps "
                          f"its inputs to zero (see {cfg.run.out}/logs/{n}.log)", file=sys.stderr)
            if (plant == 0 or plant_stop) and rec == 0:
                # controllers and WAMS stop on the plant's stop tick
                for name, p in sup.children.items():
                    if name == "dashboard":    # serves until the launcher stops it
                        continue
                    try:
                        p.wait(timeout=GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                rc = plant if plant_stop else 0
                sv.poll(0.3)            # the recorder's last status (a write error) may be in flight
                lost = [n for n in cfg.controllers() if sup.children[n].poll() not in (None, 0)]
                if plant_stop:
                    pass                # the grid's stop says most: degraded and lost are in summary.json
                elif lost:
                    rc = 5
                elif sv.record_problems:
                    rc = 6
                break
            if time.monotonic() > t_end:
                print(f"launch: timed out after {limit:.0f} s", file=sys.stderr)
                rc = 3
                break
    except ChildExit as exc:
        if sv is not None and sv.bar is not None:
            sv.bar.close()
        for line in exc.lines:
            print(f"launch: {line} (log: {cfg.run.out}/logs)", file=sys.stderr)
        rc = 2
    except KeyboardInterrupt:
        print("launch: interrupted, stopping every process", file=sys.stderr)
        rc = 130
    finally:
        if sv is not None:
            sv.close()
        sup.stop_all()
        _write_report(cfg, sup, sv, rc)
        _amend_summary(cfg, sup, sv, rc)
    return rc


def _wait_for_dashboard(sup: Supervisor, port: int, timeout: float, viewer_s: float = 0.0) -> None:
    """Before the first step, wait (at most ``timeout`` s) for the live view to serve, so that it
    shows the run from its start, and then (at most ``viewer_s`` s) for a page to be connected to
    it; once the run goes, nothing waits for it."""
    import json
    import urllib.request

    end = time.monotonic() + timeout
    p = sup.children.get("dashboard")
    served = False
    while time.monotonic() < end and p is not None and p.poll() is None:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                served = True
                break
        except OSError:
            time.sleep(0.2)
    if not served:
        why = f"exited with code {p.poll()}" if p is not None and p.poll() is not None else f"not serving after {timeout:g} s"
        print(f"launch: dashboard {why}; the run goes on without it (log: {sup.cfg.run.out}/logs/dashboard.log)",
              file=sys.stderr)
        return
    end = time.monotonic() + viewer_s
    while time.monotonic() < end and p.poll() is None:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state", timeout=2.0) as r:
                if json.loads(r.read()).get("viewers", 0) > 0:
                    return
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    if viewer_s > 0:
        print(f"launch: no page connected to the dashboard within {viewer_s:g} s; the run goes on", file=sys.stderr)


def lost_and_restarted(cfg: RunConfig, sup: Supervisor) -> tuple[list[str], list[str], dict]:
    """(controllers lost: died and not running at the end, processes restarted, every process's
    end: exit code of its last start, starts, whether it died)."""
    ends = {}
    for n, p in sup.children.items():
        code = p.poll()
        died = code not in (None, 0) and n not in sup.terminated and not (n == "plant" and code in STOP_CODES)
        ends[n] = {"exit": code, "starts": sup.starts.get(n, 0), "died": died,
                   "stopped_by_launcher": n in sup.terminated}
    lost = [n for n in cfg.controllers() if ends.get(n, {}).get("died")]
    restarted = [n for n, e in ends.items() if e["starts"] > 1]
    return lost, restarted, ends


def _amend_summary(cfg: RunConfig, sup: Supervisor, sv, rc: int) -> None:
    """Add to the recorder's summary.json how every process ended (``process_ends``), which
    processes died (``died``), were restarted (``restarted``), which controllers were lost
    (``controllers_lost``), ``degraded`` and the launch's ``rc``; or say why there is none."""
    import json

    from ..results import write_json

    path = Path(cfg.run.out) / "summary.json"
    lost, restarted, ends = lost_and_restarted(cfg, sup)
    problems = sv.record_problems if sv is not None else []
    try:
        s = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        why = "; ".join(problems) or f"{exc}"
        if rc not in (2, 4, 130):
            print(f"launch: no summary.json: {why}", file=sys.stderr)
        return
    died = [n for n, e in ends.items() if e["died"]]
    s.update({"rc": rc, "degraded": bool(lost), "controllers_lost": lost, "restarted": restarted,
              "died": died, "process_ends": ends, "record_problems": problems})
    # a process that died never said so: its last status ("running") is what it said before, not its state
    for n in died:
        p = s.setdefault("processes", {}).setdefault(n, {})
        if "state" in p:
            p["last_reported_state"] = p["state"]
        p["state"] = "lost" if n in lost else "died"
    try:
        write_json(path, s)
    except OSError as exc:
        print(f"launch: could not add the process ends to {path}: {exc.strerror or exc}", file=sys.stderr)


def _write_report(cfg: RunConfig, sup: Supervisor, sv, rc: int) -> None:
    """``launcher.json``: how each process ended (exit code of its last start, number of starts,
    whether the launcher had to stop it) and the supervisor's notes; written after every launch."""
    import json

    procs = {n: {"starts": sup.starts.get(n, 0), "exit": p.poll(), "stopped_by_launcher": n in sup.terminated}
             for n, p in sup.children.items()}
    doc = {"rc": rc, "processes": procs, "notes": sv.notes if sv is not None else []}
    path = Path(cfg.run.out) / "launcher.json"
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1))
        os.replace(tmp, path)
    except OSError as exc:      # a full disk, permissions: say so, no traceback, no .tmp left
        try:
            tmp.unlink()
        except OSError:
            pass
        print(f"launch: could not write {path}: {exc.strerror or exc} (exit code {rc})", file=sys.stderr)
