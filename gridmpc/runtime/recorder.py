"""The recorder process: listens to the run (time series, deliveries, statuses, clock, faults) and
writes what ``gridmpc run`` writes.

``timeseries.csv`` is appended and flushed as the plant's Trace rows arrive (and fsync'ed at most
every ``FSYNC_S`` seconds), so after a crash of any process the file is readable and complete up
to the last Trace received; ``summary.json`` (the same figures as
``gridmpc run``, plus message counts, drops, command latencies and every process's last status) is
written when the plant stops the run, and refreshed every few seconds before that.

Faults: every FaultCommand seen on the bus is listed with its acknowledgements and with J_omega and
J_tie over the ``FAULT_WINDOW`` seconds before and after its application time (``t_apply``: the
time asked for, or, for a fault sent for "now", the time its owner applied it); ``events`` are the
plant events of the run as ``gridmpc run`` lists them (the scenario's and those of the injected
grid faults); the Status notes of every process (fallback entered or left, a controller silent or
rejoined, inputs ramped, processes killed or restarted) are listed in time order as
``process_events``. ``modes_measured``: see :mod:`gridmpc.measured_modes`.
"""
from __future__ import annotations

import os
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from .listener import Listener
from .bus import Bus
from .guard import parse_note
from ..stops import parse_stop_note
from .context import RunContext
from ..measured_modes import measured_modes
from ..metrics import integral, j_omega, j_osc, j_tie, tie_column
from ..results import write_json

FAULT_WINDOW = 2.0   # s: J before / after an injected fault is taken over this window
FSYNC_S = 1.0        # s of wall time between two fsyncs of timeseries.csv (flushed at every Trace)


class RecorderProcess(Listener):
    HANDLERS = {"trace": "on_trace", "status": "on_status", "fault": "on_fault", "fault_ack": "on_ack",
                "op": "on_op", "est": "on_estimates"}

    def __init__(self, ctx: RunContext, log):
        self.ctx = ctx
        self.log = log
        self.out = Path(ctx.cfg.run.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.csv = self.out / "timeseries.csv"
        self.fd = None                 # timeseries.csv, written with whole rows (os.write)
        self.good = 0                  # its size after the last whole row written
        self.write_errors: list[str] = []
        self.fmt = None
        self.t_fsync = 0.0
        self.cols = None
        self.rows: list[np.ndarray] = []
        self.t_last = -1.0
        self.status: dict[str, dict] = {}
        self.latency = defaultdict(list)   # area -> t_apply - answers [s]
        self.lost = Counter()
        self.no_data = Counter()
        self.counts = Counter()
        self.finished = False
        self.faults: dict[str, dict] = {}
        self.ops: dict[str, dict] = {}        # operator commands (gridmpc rearm) and their answers
        self.events: list[dict] = []
        self.bus = None
        self.est: dict[str, tuple] = {}   # area -> (columns, [rows]) of its state estimates (est/<area>)
        self.tick_wall: dict[float, float] = {}   # real time: control instant -> wall time of its ClockTick

    def on_trace(self, tr) -> None:
        rows = tr.rows
        if self.cols is None:
            self.cols = list(tr.columns)
            self.fmt = ",".join(["%.15g"] * len(self.cols))     # as np.savetxt(fmt="%.15g")
            self._open_csv()
        elif list(tr.columns) != self.cols:
            self.counts["trace_columns_changed"] += 1
            return
        keep = rows[:, 0] > self.t_last + 1e-12
        rows = rows[keep]
        if not rows.size:
            return
        self.t_last = float(rows[-1, 0])
        self.rows.append(rows)
        if self.fd is None:
            return                     # the file could not be written: the rows stay for the summary
        fmt = self.fmt
        self._write("".join([fmt % tuple(r) + "\n" for r in rows.tolist()]).encode())
        now = time.monotonic()
        if self.fd is not None and now - self.t_fsync >= FSYNC_S:
            try:
                os.fsync(self.fd)
            except OSError as exc:
                self._write_failed(exc)
            self.t_fsync = now

    # ------------------------------------------------------------------ the record on disk
    def _open_csv(self) -> None:
        """Open timeseries.csv: a restarted recorder goes on after the last whole row of the file
        it finds with the same columns (a torn last row is cut off first); else a new file."""
        header = (",".join(self.cols) + "\n").encode()
        try:
            t_last = repair_csv(self.csv, header)
            if t_last is not None:
                self.fd = os.open(self.csv, os.O_WRONLY | os.O_APPEND)
                self.good = os.fstat(self.fd).st_size
                self.t_last = t_last
                self.counts["csv_resumed"] += 1
                return
            self.fd = os.open(self.csv, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            self.good = 0
            self._write(header)
        except OSError as exc:
            self._write_failed(exc)

    def _write(self, data: bytes) -> None:
        """Append whole rows; on an error the file is cut back to its last whole row."""
        view = memoryview(data)
        try:
            while view:
                n = os.write(self.fd, view)
                view = view[n:]
            self.good += len(data)
        except OSError as exc:
            try:
                os.ftruncate(self.fd, self.good)      # shrinking works on a full disk too
            except OSError:
                pass
            self._write_failed(exc)

    def _write_failed(self, exc: OSError) -> None:
        """Say so first (console of the launch via a Status note, and the log), then go on without
        the file: the rows stay in memory for the summary."""
        what = f"cannot write {self.csv}: {exc.strerror or exc} (errno {exc.errno}); the file keeps the rows up to " \
               f"t={self.t_last:.3f} s, whole; later rows are kept for the summary only"
        self.write_errors.append(what)
        self.counts["write_errors"] += 1
        if self.fd is not None:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = None
        self.report("degraded", what)
        try:
            self.log.error(what)
        except Exception:  # noqa: BLE001 - a full disk may take the log too
            pass

    def report(self, state: str, note: str = "") -> None:
        """The recorder's Status (its state and notes reach the launcher's console)."""
        if self.bus is None:
            return
        from .status import publish_status

        try:
            publish_status(self.bus, "recorder", max(self.t_last, 0.0), state, self.counts, note[:4096])
        except Exception as exc:  # noqa: BLE001 - the bus going away must not take the record with it
            self.log.warning("could not publish the recorder's status: %s", exc)

    def write_summary(self, final: bool) -> bool:
        """summary.json, or (on a write error) the reason on the console and in the log."""
        try:
            write_json(self.out / "summary.json", self.summary(final=final))
            return True
        except OSError as exc:
            what = f"cannot write {self.out / 'summary.json'}: {exc.strerror or exc} (errno {exc.errno})"
            if what not in self.write_errors:
                self.write_errors.append(what)
                self.report("degraded", what)
                try:
                    self.log.error(what)
                except Exception:  # noqa: BLE001
                    pass
            return False

    def on_delivery(self, d, cmd=None) -> None:
        """Command latency is counted only for a delivery of a command its controller signed (auth
        on: ``cmd`` is that command, verified by the bus), never for a rejected or forged one."""
        if self.ctx.cfg.bus.auth and not (d.lost and d.origin == "wams") and (
                cmd is None or cmd.seq != d.origin_seq or cmd.sender != d.origin):
            self.counts["deliveries_unsigned"] += 1
            return
        if d.lost and d.origin == "wams":
            self.no_data[d.area] += 1     # no measurements reached the controller: nothing was sent
        elif d.lost:
            self.lost[d.area] += 1
        elif self.ctx.cfg.run.clock == "lockstep":
            self.latency[d.area].append(d.t_apply - d.answers)          # sim time, both
        else:
            # real time: on the wall clock, both ends: the delivery's time (the WAMS's wall clock)
            # minus the wall time the plant published the instant the command answers
            w = self.tick_wall.get(round(d.answers, 9))
            if w is None:
                self.counts["latency_unmatched"] += 1
            else:
                self.latency[d.area].append(d.t_send - w)

    def on_tick(self, tick) -> None:
        if self.ctx.cfg.run.clock != "lockstep":
            self.tick_wall[round(tick.t_meas, 9)] = tick.t_send
            if len(self.tick_wall) > 600:                  # the last minute of instants at 10 Hz
                for k in sorted(self.tick_wall)[:100]:
                    del self.tick_wall[k]

    def on_fault(self, f) -> None:
        e = self.faults.setdefault(f.fault_id, {"id": f.fault_id, "acks": []})
        e.update({"kind": f.kind, "params": dict(f.params), "t_apply": f.t_apply, "sender": f.sender})

    def on_ack(self, a) -> None:
        e = self.ops.get(a.fault_id) or self.faults.setdefault(a.fault_id, {"id": a.fault_id, "acks": []})
        e["acks"].append({"by": a.sender, "accepted": a.accepted, "reason": a.reason, "t": a.t_meas})

    def on_op(self, op) -> None:
        """An operator command: listed in ``operator_commands`` with the plant's answer (not a fault)."""
        early = self.faults.get(op.command_id)
        acks = self.faults.pop(op.command_id)["acks"] if early is not None and "kind" not in early else []
        self.ops.setdefault(op.command_id, {"id": op.command_id, "action": op.action, "area": op.area,
                                            "reason": op.reason, "by": op.sender, "acks": acks})

    def on_estimates(self, msg) -> None:
        cols, rows = self.est.setdefault(msg.sender, (tuple(msg.columns), []))
        if tuple(msg.columns) != cols:
            self.counts["est_columns_changed"] += 1
            return
        r = msg.rows
        if rows:
            r = r[r[:, 0] > rows[-1][-1, 0] + 1e-12]
        if len(r):
            rows.append(r)

    def estimation(self, col: dict, t0: float) -> dict:
        """summary.json's ``estimation``: each controller's estimates against the plant's rows
        (``gridmpc.metrics.estimation_entry``, as in ``gridmpc run``)."""
        from area_controller.areas import inertia

        from ..metrics import estimation_entry

        ps = self.ctx.ps
        M = inertia(ps)
        w = {int(g): M[i] for g, i in ps.gen_idx.items()}
        out = {}
        for area, (cols, rows) in sorted(self.est.items()):
            if rows and all(c in col for c in cols if c.startswith(("delta_G", "omega_G"))):
                out[area] = estimation_entry(cols, np.vstack(rows), col, w, t0)
        return out

    def on_status(self, msg) -> None:
        self.status[msg.process] = {"state": msg.state, **msg.counters}
        if msg.note:
            self.events.append({"t": msg.t_meas, "process": msg.process, "state": msg.state, "note": msg.note})

    def fault_report(self, t, om, p12) -> list[dict]:
        out = []
        for e in sorted(self.faults.values(), key=lambda e: (e.get("t_apply") is None, e.get("t_apply") or 0.0)):
            e = dict(e)
            ta = e.get("t_apply")
            e["t_requested"] = ta
            if ta is None:     # sent for "now": its owner applied it at the time of its answer
                ta = min((a["t"] for a in e["acks"] if a["accepted"]), default=None)
                e["t_apply"] = ta
            e["accepted"] = any(a["accepted"] for a in e["acks"])
            if ta is not None and t.size:
                for label, lo, hi in (("before", ta - FAULT_WINDOW, ta), ("after", ta, ta + FAULT_WINDOW)):
                    m = (t >= lo) & (t <= hi)
                    if m.sum() > 2:
                        e[f"J_omega_{label}"] = j_omega(t[m], om[m], float(t[m][0]))
                        e[f"J_tie_{label}"] = integral(t[m], (p12[m] - p12[0]) ** 2, float(t[m][0]))
            out.append(e)
        return out

    def plant_events(self, faults: list[dict], t_end: float) -> list[dict]:
        """The plant events up to t_end: the scenario's and the injected grid faults' (with their id)."""
        from ..faults import FaultError, grid_events, parse

        out = [{"t": e.t, "event": e.describe()} for e in self.ctx.scenario.events if e.t <= t_end]
        for f in faults:
            if f.get("t_apply") is None or not f.get("accepted") or f.get("kind") is None:
                continue
            try:
                spec = parse(f["kind"], dict(f.get("params") or {}), f["t_apply"], f["id"])
                if spec.owner != "plant":
                    continue
                out += [{"t": e.t, "event": e.describe(), "fault_id": f["id"]}
                        for e in grid_events(spec, f["t_apply"]) if e.t <= t_end]
            except FaultError:
                continue
        return sorted(out, key=lambda e: e["t"])

    def _areas(self):
        from area_controller.areas import load_areas

        try:
            return load_areas(self.ctx.cfg.run.areas, self.ctx.ps)
        except Exception:  # noqa: BLE001 - no angle differences then, the tie flows still count
            return None

    def summary(self, final: bool) -> dict:
        s = {"case": self.ctx.cfg.run.case, "scenario": self.ctx.scenario.name, "scheme": self.ctx.cfg.run.scheme,
             "clock": self.ctx.cfg.run.clock, "complete": final, "state": self.ctx.cfg.run.state,
             "pmu_noise": self.ctx.cfg.run.pmu_noise, "pmu_rate": self.ctx.cfg.wams.pmu_rate,
             "wams": {"latency_ms": self.ctx.cfg.wams.latency_ms, "jitter_ms": self.ctx.cfg.wams.jitter_ms,
                      "loss": self.ctx.cfg.wams.loss}}
        from .c37118_io import summary_of
        if summary_of(self.ctx.cfg):
            s["c37118"] = summary_of(self.ctx.cfg, self.status.get("plant"))
        if self.rows:
            data = np.vstack(self.rows)
            col = {c: data[:, i] for i, c in enumerate(self.cols)}
            t = col["t"]
            t0 = max((e.t for e in self.ctx.scenario.events), default=0.0)
            om = np.column_stack([col[c] for c in self.cols if c.startswith("omega_G")])
            p12 = col[tie_column(self.cols)]
            u = np.column_stack([col[c] for c in self.cols if c.startswith("u_")])
            M = self.ctx.ps.mac.H / self.ctx.ps.mac.s if om.shape[1] == self.ctx.ps.mac.n else None
            s.update({"duration_s": float(t[-1]), "clearing_time_s": t0, "J_omega": j_omega(t, om, t0),
                      "J_osc": j_osc(t, om, t0, M),
                      "J_tie": j_tie(t, p12, t0),
                      "u_max_abs": float(np.max(np.abs(u))), "samples": int(t.size)})
            if self.est:
                s["estimation"] = self.estimation(col, t0 + 0.2)
            s["faults"] = self.fault_report(t, om, p12)
            s["events"] = self.plant_events(s["faults"], float(t[-1]))
            if final:     # the mode meter runs once, on the whole record; a figure derived from
                try:      # the record never costs the summary
                    s["modes_measured"] = measured_modes(col, [e["t"] for e in s["events"]], self.ctx.ps,
                                                         self._areas())
                except Exception as e:  # noqa: BLE001
                    self.log.error("mode meter failed: %s: %s", type(e).__name__, e)
                    s["modes_measured"], s["modes_measured_error"] = [], f"{type(e).__name__}: {e}"
        else:
            s["faults"] = self.fault_report(np.zeros(0), None, None)
            s["events"] = []
        s["process_events"] = sorted(self.events, key=lambda e: e["t"])
        # the plant's stop before the end time (a loss of synchronism...): why and when (gridmpc.stops)
        s["duration_requested_s"] = self.ctx.cfg.run.duration
        s["stopped"] = next((r for r in (parse_stop_note(e["note"]) for e in s["process_events"]
                                         if e["process"] == "plant") if r), None)
        s["operator_commands"] = list(self.ops.values())
        # the do-no-harm guard's trips and re-arms (the plant's Status notes, gridmpc.runtime.guard)
        guard = [g for g in (parse_note(e["note"]) for e in s["process_events"] if e["process"] == "plant") if g]
        s["guard_trips"] = [{k: g[k] for k in ("t", "area", "input", "reason")} for g in guard if g["what"] == "tripped"]
        s["guard_rearms"] = [{k: g[k] for k in ("t", "area", "input", "reason")} for g in guard if g["what"] == "re-armed"]
        ctrl = {k: v for k, v in self.status.items() if k not in ("plant", "wams", "recorder", "launcher")}
        med = [v.get("qp_us_median") for v in ctrl.values() if "qp_us_median" in v]
        p99 = [v.get("qp_us_p99") for v in ctrl.values() if "qp_us_p99" in v]
        s["qp_ms_median"] = float(np.median(med)) / 1e3 if med else None
        s["qp_ms_p99"] = float(max(p99)) / 1e3 if p99 else None
        s["qp_failures"] = int(sum(v.get("mpc_failures", 0) + v.get("mpc_late", 0) + v.get("mpc_nonfinite", 0)
                                   for v in ctrl.values()))
        s["qp_solves"] = int(sum(v.get("mpc_solves", 0) for v in ctrl.values()))     # as in `gridmpc run`
        s["messages"] = dict(self.counts)
        s["command_latency_ms"] = {a: {"n": len(v), "median": float(np.median(v) * 1e3), "p99": float(np.percentile(v, 99) * 1e3),
                                       "max": float(np.max(v) * 1e3)} for a, v in self.latency.items() if v}
        s["commands_lost"] = dict(self.lost)
        s["instants_without_data"] = dict(self.no_data)
        s["processes"] = dict(self.status)
        if self.bus is not None:      # the recorder's own receive counters (it sends no status)
            s["processes"]["recorder"] = {"state": "stopped" if final else "running", **self.bus.counters()}
        return s

    def run(self, bus: Bus) -> int:
        self.bus = bus
        last = time.monotonic()
        try:
            while True:
                got = bus.recv(timeout=0.5)
                if got is not None:
                    kind, msg = self._handle(got)
                    if kind == "clock" and msg.phase != "stop":
                        self.on_tick(msg)
                    elif kind == "clock" and msg.phase == "stop" and msg.sender == "plant":
                        self.finished = True
                        self._drain(bus, 1.0)
                        self._close_csv()
                        ok = self.write_summary(final=True)
                        self.report("stopped" if ok and not self.write_errors else "degraded",
                                    "record incomplete: " + "; ".join(self.write_errors) if self.write_errors else "")
                        time.sleep(0.2)        # let the last status go out
                        return 0
                if time.monotonic() - last > 3.0:
                    self.write_summary(final=False)
                    last = time.monotonic()
        finally:
            self._close_csv()
            if not self.finished:     # stopped early (SIGTERM, crash of the run): keep what we have
                try:
                    self.write_summary(final=False)
                except Exception as exc:  # noqa: BLE001 - never lose the time series over the summary
                    self.log.error("could not write summary.json: %s", exc)

    def _close_csv(self) -> None:
        if self.fd is None:
            return
        try:
            os.fsync(self.fd)
        except OSError as exc:
            self._write_failed(exc)
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def _drain(self, bus: Bus, seconds: float) -> None:
        """Collect what is still in flight (the last statuses and rows) for a moment."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            got = bus.recv(timeout=0.1)
            if got is not None:
                self._handle(got)

    def _handle(self, got) -> tuple[str, object]:
        """Count a received message and hand it to its handler (a delivery with the command it
        carries); returns its kind and the message."""
        kind, _key, msg, _tw = got
        self.counts[kind] += 1
        if kind == "act":
            self.on_delivery(msg, getattr(got, "inner", None))
        else:
            self.on_message(kind, msg)
        return kind, msg


def repair_csv(path: Path, header: bytes) -> float | None:
    """Make ``path`` end with a whole row (cut a torn last row off) if it is a time series with this
    header; returns the time of its last row (-1 when it has none), or None when there is no such
    file (missing, empty, other columns) and a new one is to be written."""
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return None
    if size < len(header):
        return None
    with open(path, "rb+") as fh:
        if fh.read(len(header)) != header:
            return None
        tail = min(size - len(header), 1 << 16)
        fh.seek(size - tail)
        buf = fh.read(tail)
        cut = buf.rfind(b"\n")
        end = size - tail + cut + 1 if cut >= 0 else len(header)
        if end < size:
            fh.truncate(end)        # a torn row: back to the last whole one
        if end == len(header):
            return -1.0
        fh.seek(max(len(header), end - (1 << 16)))
        lines = fh.read(end - fh.tell()).splitlines()
        return float(lines[-1].split(b",", 1)[0]) if lines and lines[-1] != header.strip() else -1.0


def main(ctx: RunContext, log) -> int:
    proc = RecorderProcess(ctx, log)
    with Bus(ctx.cfg, "recorder", ctx.registry()) as bus:
        k = bus.keys
        # only what it records: decoding every PMU frame and PDC set as well would double its CPU
        for key in (k.trace(), k.act_all(), k.status_all(), k.clock(), k.fault(), k.fault_ack(), k.op(), k.est_all()):
            bus.subscribe(key)
        bus.declare_alive()
        return proc.run(bus)
