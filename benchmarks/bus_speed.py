"""Bus speed: what the distributed runtime pays for its messages, its Zenoh hops and its processes.

1. Codec: median and p99 cost [us] of ``msg.pack()`` and ``bus_schemas.decode(raw, expected=...)``,
   and the encoded size [bytes], of the hot-path messages: a generator PMUFrame, a bus PMUFrame
   with one line, a MeasurementSet of one area (10 frames, as area A1 of paper70), an AreaState
   (x of 60 floats, and 133 as area A2 of paper70), a ControlCommand and a Delivery (8 inputs).
2. Zenoh round trip between two OS processes over loopback (peer mode, tcp/127.0.0.1, multicast
   scouting off, one free port per process, :class:`gridmpc.runtime.bus.Bus` on both sides): the "plant"
   publishes an AreaState, the "controller" process decodes it and answers with a ControlCommand,
   which the plant decodes. Back to back (as under the lockstep clock) and paced every 10 ms (as
   under the real-time clock), after a warm-up; median, p90, p99 and max [ms], and the median of each
   leg (both processes read the same CLOCK_MONOTONIC). Target: median < 1 ms.
3. End to end: coord2 on paper70 / fault-bus1 run in one process (``run_closed_loop``, what
   ``gridmpc run`` calls) and distributed in lockstep with zero latency (``launcher.launch``: plant,
   WAMS, two area controllers and the recorder as separate processes). The distributed run's startup,
   control loop and shutdown are split by the plant's status heartbeats (status/plant, one every
   10 control steps), which this script watches with a bus participant of its own; the CPU time
   (user + system) of every process is read from /proc while it runs (Linux). Target:
   distributed / in-process < 2 (control loop against control loop). Message authentication is
   on, as in ``gridmpc launch`` (``--no-auth``: off).
4. Authentication (``bus_schemas.auth``): signing and verifying one envelope of each hot-path
   message [us], and the bytes the envelope adds (7 receivers' tags).

Prints figures only (no pass/fail):

    .venv/bin/python benchmarks/bus_speed.py            # 20 000 codec calls, 2000 round trips, 20 s run
    .venv/bin/python benchmarks/bus_speed.py --quick    # 3000 codec calls, 300 round trips, 5 s run
    .venv/bin/python benchmarks/bus_speed.py --e2e [--duration 20] [--repeat 5] [--no-auth]   # part 3 only
    .venv/bin/python benchmarks/bus_speed.py --e2e --tls [--repeat 3]   # part 3 over tcp/ and tls/, interleaved

On a shared machine the end-to-end figures vary by some 20 % from run to run (both runs are
CPU-bound): ``--repeat`` runs the comparison several times and prints the median ratio.

Measured (2 cores, python 3.11; codec medians pack / decode). A: one frame a message, validators
on every field; B: PMUBatch, fast-path checks, early PDC sets; C: MeasurementSet/PMUBatch version 2
(frames as columns), the controllers off the clock (the plant's status ends their run), the
recorder's rows and the plant's heartbeat sent after the commands are in. C was measured while
another job kept about one of the two cores busy (the in-process loop then takes 1.6-2.2 s instead
of 1.6), so its ratios are pessimistic; B measured under the same load gave 4.3-5.3 s and 2.0-3.0.

==========================  ======================  ======================  ===========================
                            A                       B                       C
==========================  ======================  ======================  ===========================
PMUFrame (bus, 1 line)      7.8 / 75 us             3.8 / 10 us             (unchanged)
MeasurementSet (10 frames)  71 / 518 us             31-34 / 92-98 us,       17 / 39 us, 1.1 kB
                                                    2.0 kB
AreaState (x 60) / Command  5.1 / 26, 3.1 / 22 us   2.8 / 10, 2.7 / 8 us    (unchanged)
Zenoh round trip, b2b       median 0.67-0.74 ms     median 0.58 ms          median 0.57 ms
distributed control loop    12.4-13.7 s (in-proc.   4.0-4.3 s (in-process   3.9-4.5 s (in-process
(20 s run)                  3.9 s: ratio 3.2-3.5)   1.6-1.8 s: ratio        1.7-2.2 s: ratio 2.04-2.45,
                                                    2.4-2.6)                median of 3: 2.07)
CPU in the control loop     -                       plant 2.3-2.5, wams     plant 2.4-2.8, wams 1.3-1.5,
                                                    1.4-1.6, recorder 0.45, recorder 0.5, A1/A2 0.7
                                                    A1/A2 0.7-0.85 (sum     (sum 5.5-6.0)
                                                    5.5-6.1)
control instant, tick ->    -                       7.3 ms (traced)         4.2 ms (traced)
commands back at the plant
==========================  ======================  ======================  ===========================
"""
from __future__ import annotations

import argparse
import json
import logging
import multiprocessing as mp
import os
import secrets
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
logging.disable(logging.WARNING)

from bus_schemas import (AreaState, ClockTick, ControlCommand, Delivery, MeasurementSet,  # noqa: E402
                         PMUFrame, decode, layout_hash)
from bus_schemas.auth import Verifier, generate_keyrings, seal, write_keyrings  # noqa: E402
from gridmpc.runtime.bus import Bus  # noqa: E402
from gridmpc.runtime.launcher import free_ports, launch  # noqa: E402
from gridmpc.runtime.runconfig import RunConfig  # noqa: E402

AREA = "A1"
N_INPUTS = 8                      # area A1 of paper70: 7 exciters + 1 TCSC
RTT_TARGET_MS = 1.0
RATIO_TARGET = 2.0
PACED_PERIOD_S = 0.010


@dataclass
class Stats:
    median: float
    p90: float
    p99: float
    max: float
    n: int

    @classmethod
    def of(cls, xs) -> "Stats":
        a = np.asarray(xs, dtype=float)
        return cls(float(np.median(a)), float(np.percentile(a, 90)), float(np.percentile(a, 99)),
                   float(a.max()), int(a.size))


# ============================================================================ 1. codec

def _frame(pmu_id: str, bus: int, t: float, lines: tuple[str, ...] = (), gen: bool = True) -> PMUFrame:
    rng = np.random.default_rng(bus)
    return PMUFrame(sender="plant", seq=1000 + bus, t_meas=t, t_send=t, pmu_id=pmu_id, area=AREA, bus=bus,
                    vm=1.01, va=0.2786, freq=60.0013, rocof=-0.012, line_ids=lines,
                    p=rng.normal(size=len(lines)), q=rng.normal(size=len(lines)),
                    gen_p=6.5 if gen else None, gen_q=0.7877 if gen else None)


def area_frames(t: float = 12.3) -> tuple[PMUFrame, ...]:
    """The PMU frames of area A1 of paper70: 7 generator PMUs and 3 bus PMUs with one line each."""
    gens = [_frame(f"G{g}", 52 + g, t) for g in range(10, 17)]
    buses = [_frame(f"B{b}", b, t, lines=(f"{b}-{k}",), gen=False) for b, k in ((1, 27), (9, 8), (70, 2))]
    return tuple(gens + buses)


def area_state(n_x: int, t: float = 12.3, seq: int = 1, t_send: float | None = None) -> AreaState:
    rng = np.random.default_rng(n_x)
    return AreaState(sender="plant", seq=seq, t_meas=t, t_send=t if t_send is None else t_send, area=AREA,
                     x=rng.normal(size=n_x), layout=layout_hash([f"s{i}" for i in range(n_x)]),
                     y=rng.normal(size=7))


INPUT_NAMES = tuple(f"exc_G{g}" for g in range(10, 17)) + ("tcsc_1",)


def control_command(t: float = 12.3, seq: int = 1, t_send: float | None = None) -> ControlCommand:
    return ControlCommand(sender=AREA, seq=seq, t_meas=t, t_send=t if t_send is None else t_send, area=AREA,
                          u=np.linspace(-0.05, 0.05, N_INPUTS), input_names=INPUT_NAMES, mode="mpc", answers=t)


def hot_path_messages() -> list[tuple[str, object]]:
    fr = area_frames()
    return [
        ("PMUFrame (generator)", fr[0]),
        ("PMUFrame (bus, 1 line)", fr[-1]),
        (f"MeasurementSet ({len(fr)} frames)", MeasurementSet(sender="wams", seq=7, t_meas=12.3, t_send=12.3,
                                                              area=AREA, complete=True, missing=(), frames=fr)),
        ("AreaState (x 60, y 7)", area_state(60)),
        ("AreaState (x 133, y 7)", area_state(133)),
        (f"ControlCommand ({N_INPUTS} u)", control_command()),
        (f"Delivery ({N_INPUTS} u)", Delivery(sender="wams", seq=9, t_meas=12.3, t_send=12.3, area=AREA,
                                              answers=12.3, t_apply=12.3, lost=False, origin=AREA, origin_seq=1,
                                              u=np.linspace(-0.05, 0.05, N_INPUTS), input_names=INPUT_NAMES,
                                              mode="mpc")),
    ]


def _time_calls(fn, n: int) -> np.ndarray:
    """Per-call wall time [us] of n calls of fn (after 200 warm-up calls)."""
    for _ in range(200):
        fn()
    out = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        t0 = clock()
        fn()
        out[i] = clock() - t0
    return out / 1e3


def bench_codec(n: int) -> list[dict]:
    rows = []
    for label, msg in hot_path_messages():
        raw = msg.pack()
        cls = type(msg)
        if decode(raw, expected=cls) != msg:
            print(f"   note: {label} does not decode to an equal message", file=sys.stderr)
        enc = _time_calls(msg.pack, n)
        dec = _time_calls(lambda: decode(raw, expected=cls), n)
        rows.append({"label": label, "bytes": len(raw), "enc": Stats.of(enc), "dec": Stats.of(dec)})
    return rows


def _print_columns(spec: list[tuple[str, int, str]], rows) -> None:
    """A table: ``spec`` is (header, width, format) per column, the first left-aligned; ``rows``
    are tuples of values in column order."""
    print("   " + " ".join(f"{h:{w}s}" if i == 0 else f"{h:>{w}s}" for i, (h, w, _f) in enumerate(spec)))
    for r in rows:
        print("   " + " ".join(f"{v:{w}{f}}" for (_h, w, f), v in zip(spec, r)))


def print_codec(rows: list[dict], n: int) -> None:
    print(f"\n1. codec: msg.pack() and decode(raw, expected=...), {n} calls each [us]")
    _print_columns([("message", 28, "s"), ("bytes", 6, "d"), ("pack med", 9, ".1f"), ("pack p99", 9, ".1f"),
                    ("dec med", 8, ".1f"), ("dec p99", 8, ".1f")],
                   [(r["label"], r["bytes"], r["enc"].median, r["enc"].p99, r["dec"].median, r["dec"].p99)
                    for r in rows])


# ============================================================================ 4. authentication

def bench_auth(n: int) -> list[dict]:
    """Signing (``seal``: one SHA-256 over the message and one HMAC per receiver, 7 receivers as in
    a 2-area run) and verifying (``Verifier.check`` + ``commit``: the envelope unpacked, one HMAC,
    the publishing right, the window and the counter) of the hot-path messages [us], and the bytes
    the envelope adds."""
    rings = generate_keyrings(["plant", "wams", "recorder", "A1", "A2", "launcher", "injector"])
    rows = []
    for label, msg in hot_path_messages():
        raw = msg.pack()
        signer = {"cmd": "A1"}.get(msg.TYPE, "wams" if msg.TYPE in ("dlv", "mset") else "plant")
        kind = {"pmu": "pmu", "mset": "pdc", "state": "state", "cmd": "ctrl", "dlv": "act"}.get(msg.TYPE, "state")
        key = f"gridmpc/bench/{kind}/A1" + ("/B1" if kind == "pmu" else "")
        receiver = "A1" if signer == "wams" else "wams" if signer != "wams" else "plant"
        v = Verifier(rings[receiver if receiver != signer else "plant"], window_s=1e9)
        ctr = iter(range(1, 10 ** 9))
        sign = _time_calls(lambda: seal(rings[signer], key, raw, next(ctr), time.time()), n)
        envs = [seal(rings[signer], key, raw, i, time.time()) for i in range(1, n + 201)]   # + the warm-up
        it = iter(envs)

        def check():
            o = v.check(key, kind, "A1", "B1" if kind == "pmu" else None, next(it), time.time())
            v.commit(key, o)
        ver = _time_calls(check, n)
        rows.append({"label": label, "bytes": len(raw), "extra": len(envs[0]) - len(raw),
                     "sign": Stats.of(sign), "verify": Stats.of(ver)})
    return rows


def print_auth(rows: list[dict], n: int) -> None:
    print(f"\n4. authentication: seal() (7 receivers) and Verifier.check() + commit(), {n} calls each [us]")
    _print_columns([("message", 28, "s"), ("bytes", 6, "d"), ("+env", 5, "d"), ("sign med", 9, ".1f"),
                    ("sign p99", 9, ".1f"), ("ver med", 8, ".1f"), ("ver p99", 8, ".1f")],
                   [(r["label"], r["bytes"], r["extra"], r["sign"].median, r["sign"].p99, r["verify"].median,
                     r["verify"].p99) for r in rows])


# ============================================================================ 2. Zenoh round trip

def _bus_config(run_id: str) -> RunConfig:
    """Peer mode on loopback, one free tcp port for each of the two processes; no message
    authentication (this part measures the transport; part 4 the signatures)."""
    cfg = RunConfig()
    cfg.run.id = run_id
    cfg.bus.mode = "peer"
    cfg.bus.auth = False
    cfg.bus.endpoints = {name: f"tcp/127.0.0.1:{port}"
                         for name, port in zip(("plant", "controller"), free_ports(2))}
    return cfg


def controller_main(cfg: RunConfig, results) -> None:
    """The controller process: AreaState in, ControlCommand out, until the stop tick.

    Sends back, per message, (t_meas, callback arrival, command built) on CLOCK_MONOTONIC."""
    logging.disable(logging.WARNING)
    legs = []
    with Bus(cfg, "controller") as bus:
        bus.subscribe(bus.keys.state(AREA))
        bus.subscribe(bus.keys.clock())
        bus.declare_alive()
        idle_until = time.monotonic() + 60.0
        while time.monotonic() < idle_until:
            got = bus.recv(timeout=0.5)
            if got is None:
                continue
            kind, _key, msg, t_arrival = got
            if kind == "clock":
                break
            if kind != "state":
                continue
            u = np.full(N_INPUTS, 1e-3 * float(msg.x[0]))        # "uses" the decoded state
            t_built = time.monotonic()
            cmd = ControlCommand(sender=AREA, seq=bus.next_seq(), t_meas=msg.t_meas, t_send=t_built, area=AREA,
                                 u=u, input_names=INPUT_NAMES, mode="mpc", answers=msg.t_meas)
            bus.publish(bus.keys.ctrl(AREA), cmd)
            legs.append((msg.t_meas, t_arrival, t_built))
            idle_until = time.monotonic() + 60.0
    results.put(legs)


def _one_trip(bus: Bus, tag: float, n_x: int, timeout: float):
    """Publish one AreaState tagged ``tag`` and wait for its command; None on timeout.
    Returns (t_start, t_command_arrival, t_end) on CLOCK_MONOTONIC."""
    t0 = time.monotonic()
    bus.publish(bus.keys.state(AREA), area_state(n_x, t=tag, seq=bus.next_seq(), t_send=t0))
    end = t0 + timeout
    while True:
        got = bus.recv(timeout=max(0.0, end - time.monotonic()))
        if got is None:
            return None
        kind, _key, msg, t_arrival = got
        if kind == "ctrl" and msg.answers == tag:
            return t0, t_arrival, time.monotonic()


def bench_round_trip(n_trips: int, n_paced: int, n_warm: int = 200, n_x: int = 60) -> dict:
    cfg = _bus_config("bench" + secrets.token_hex(3))
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    t_spawn = time.monotonic()
    child = ctx.Process(target=controller_main, args=(cfg, results), name="controller", daemon=True)
    child.start()
    out: dict = {"endpoints": dict(cfg.bus.endpoints)}
    try:
        with Bus(cfg, "plant") as bus:
            bus.subscribe(bus.keys.ctrl(AREA))
            bus.declare_alive()
            bus.watch_alive()
            if not bus.wait_for(["controller"], 60.0):
                raise RuntimeError("the controller process did not join within 60 s")
            out["join_s"] = time.monotonic() - t_spawn
            tag = 0.0
            # warm-up: until the first answer (subscriptions propagated), then n_warm more
            t_first = time.monotonic()
            while _one_trip(bus, tag, n_x, timeout=0.2) is None:
                tag += 1.0
                if time.monotonic() - t_first > 30.0:
                    raise RuntimeError("no answer from the controller within 30 s")
            out["first_answer_s"] = time.monotonic() - t_spawn
            for _ in range(n_warm):
                tag += 1.0
                _one_trip(bus, tag, n_x, timeout=1.0)
            runs = {}
            modes = (("back to back", n_trips, 0.0), (f"paced {PACED_PERIOD_S * 1e3:g} ms", n_paced, PACED_PERIOD_S))
            for label, n, period in modes:
                trips, lost = {}, 0
                next_t = time.monotonic()
                for _ in range(n):
                    if period:
                        next_t += period
                        wait = next_t - time.monotonic()
                        if wait > 0:
                            time.sleep(wait)
                    tag += 1.0
                    r = _one_trip(bus, tag, n_x, timeout=1.0)
                    if r is None:
                        lost += 1
                    else:
                        trips[tag] = r
                runs[label] = (trips, lost)
            bus.publish(bus.keys.clock(), _stop_tick(bus, tag))
        legs = {t: (b, c) for t, b, c in results.get(timeout=30.0)}
    finally:
        child.join(timeout=10.0)
        if child.is_alive():
            child.terminate()
            child.join(timeout=5.0)
    out["runs"] = {}
    for label, (trips, lost) in runs.items():
        rtt = [(e - a) * 1e3 for a, _d, e in trips.values()]
        up, ctrl, down, recv = [], [], [], []
        for t, (a, d, e) in trips.items():
            if t in legs:
                b, c = legs[t]
                up.append((b - a) * 1e6)
                ctrl.append((c - b) * 1e6)
                down.append((d - c) * 1e6)
                recv.append((e - d) * 1e6)
        out["runs"][label] = {"rtt": Stats.of(rtt), "lost": lost,
                              "legs_us": {k: float(np.median(v)) for k, v in
                                          (("up", up), ("ctrl", ctrl), ("down", down), ("recv", recv)) if v}}
    return out


def _stop_tick(bus: Bus, t: float) -> ClockTick:
    return ClockTick(sender="plant", seq=bus.next_seq(), t_meas=t, t_send=t, k=int(t), period=1.0, phase="stop")


def print_round_trip(rt: dict) -> None:
    eps = ", ".join(f"{k} {v}" for k, v in rt["endpoints"].items())
    print(f"\n2. Zenoh round trip plant -> controller -> plant, two processes, peer mode ({eps})")
    print(f"   AreaState (x 60) out, ControlCommand ({N_INPUTS} u) back, Bus.publish / Bus.recv on both sides")
    print(f"   controller joined {rt['join_s']:.2f} s after spawn, first answer after {rt['first_answer_s']:.2f} s")
    print(f"   {'mode':16s} {'trips':>6s} {'lost':>5s} {'median ms':>10s} {'p90 ms':>7s} {'p99 ms':>7s} {'max ms':>7s}"
          f"   legs (median us): up / controller / down / plant recv")
    for label, r in rt["runs"].items():
        s, g = r["rtt"], r["legs_us"]
        legs = " / ".join(f"{g[k]:.0f}" for k in ("up", "ctrl", "down", "recv")) if len(g) == 4 else "n/a"
        print(f"   {label:16s} {s.n:6d} {r['lost']:5d} {s.median:10.3f} {s.p90:7.3f} {s.p99:7.3f} {s.max:7.2f}"
              f"   {legs}")
    print(f"   target: median < {RTT_TARGET_MS:g} ms")
    print("   (up: state built+packed -> controller callback; controller: callback -> command built, incl. decode;")
    print("    down: command built -> plant callback, incl. pack; plant recv: callback -> decoded)")


# ============================================================================ 3. distributed vs in-process

def run_in_process(duration: float, case: str = "paper70", areas: str = "paper70-2areas",
                   scenario: str = "fault-bus1", estimator: str = "boundary", scheme: str = "coord2") -> dict:
    from area_controller.build import build_controllers
    from area_controller.schemes import MPCSettings
    from gridmpc.runner import run_closed_loop
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    t0 = time.perf_counter()
    ps = PowerSystem(load_case(case))
    sc = load_scenario(scenario)
    settings = MPCSettings().validate()
    bundles = build_controllers(ps, scheme, areas, settings, estimator=estimator)
    t_setup = time.perf_counter() - t0
    res = run_closed_loop(ps, sc, scheme, duration, areas=areas, settings=settings,
                          estimator=estimator, bundles=bundles)
    total = time.perf_counter() - t0
    return {"setup_s": t_setup, "loop_s": res.wall_s, "total_s": total, "J_omega": res.summary["J_omega"],
            "result": res}


class _HeartbeatWatcher:
    """Wall times of the plant's first "running" and its "stopped" status: a peer of its own,
    listening on an endpoint of the run's that every process connects to when it starts (so no
    early heartbeat is missed), with no liveliness token (no process waits for it)."""

    def __init__(self, cfg: RunConfig):
        self.bus = Bus(cfg, "bench")
        self.bus.subscribe(self.bus.keys.status("plant"))
        self.samples = self.bytes = 0      # every sample on the run's keys (what the bus carries) and its bytes
        self._tap = self.bus.session.declare_subscriber(f"gridmpc/{cfg.run.id}/**", self._count)
        self.first_running = None
        self.first_t = None           # sim time of the first heartbeat seen (0 unless one was missed)
        self.stopped = None
        self.beats = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.is_set():
            got = self.bus.recv(timeout=0.1)
            if got is None:
                continue
            _kind, _key, msg, t_arrival = got
            self.beats += 1
            if msg.state == "running" and self.first_running is None:
                self.first_running, self.first_t = t_arrival, msg.t_meas
            elif msg.state == "stopped" and self.stopped is None:
                self.stopped = t_arrival

    def _count(self, sample) -> None:
        self.samples += 1
        self.bytes += len(sample.payload.to_bytes())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._tap.undeclare()
        self.bus.close()


class _CpuSampler:
    """CPU time (user + system) [s] of each child process of the launch, by process name, from
    /proc/<pid>/stat every 0.1 s (Linux only; empty elsewhere). A restarted process is summed."""

    def __init__(self):
        self.cpu: dict[str, dict[int, float]] = {}
        self.samples: list[tuple[float, dict[str, float]]] = []    # (monotonic time, name -> CPU s)
        self._tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    @staticmethod
    def _name(cmd: list[str]) -> str | None:
        if "gridmpc.cli" not in cmd:
            return None
        i = cmd.index("gridmpc.cli") + 1
        if i < len(cmd) and cmd[i] == "area" and "--area" in cmd:
            return cmd[cmd.index("--area") + 1]
        return cmd[i] if i < len(cmd) else None

    def _sample(self) -> None:
        me = str(os.getpid())
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                stat = (d / "stat").read_text()
                fields = stat[stat.rindex(")") + 2:].split()
                if fields[1] != me:            # ppid
                    continue
                name = self._name((d / "cmdline").read_bytes().decode(errors="replace").split("\0"))
                if name is None:
                    continue
                self.cpu.setdefault(name, {})[int(d.name)] = (int(fields[11]) + int(fields[12])) / self._tick
            except (OSError, ValueError, IndexError):
                continue

    def _loop(self) -> None:
        if not Path("/proc/self/stat").exists():
            return
        while not self._stop.is_set():
            self._sample()
            self.samples.append((time.monotonic(), {n: sum(v.values()) for n, v in self.cpu.items()}))
            self._stop.wait(0.1)

    def between(self, t0: float, t1: float) -> dict[str, float]:
        """CPU [s] of each process between the samples nearest to monotonic times t0 and t1."""
        if not self.samples:
            return {}
        a = min(self.samples, key=lambda s: abs(s[0] - t0))[1]
        b = min(self.samples, key=lambda s: abs(s[0] - t1))[1]
        return {n: b[n] - a.get(n, 0.0) for n in b}

    def close(self) -> dict[str, float]:
        self._stop.set()
        self._thread.join(timeout=2.0)
        return {n: sum(v.values()) for n, v in self.cpu.items()}


def run_distributed(duration: float, out: Path, case: str = "paper70", areas: str = "paper70-2areas",
                    scenario: str = "fault-bus1", estimator: str = "boundary", scheme: str = "coord2",
                    auth: bool = True, tls: bool = False) -> dict:
    cfg = RunConfig()
    cfg.bus.auth, cfg.bus.tls = auth, tls
    r = cfg.run
    r.case, r.scenario, r.scheme, r.areas, r.estimator = case, scenario, scheme, areas, estimator
    r.duration, r.clock, r.out = duration, "lockstep", str(out)
    r.id = "bench" + secrets.token_hex(3)
    cfg.wams.latency_ms = cfg.wams.jitter_ms = cfg.wams.loss = 0.0
    # endpoints assigned here as launcher.prepare would, plus the watcher's
    names = cfg.processes() + ["launcher", "bench"]
    proto = "tls" if tls else "tcp"
    cfg.bus.endpoints = {n: f"{proto}/127.0.0.1:{p}" for n, p in zip(names, free_ports(len(names)))}
    if tls:                 # the run's CA and certificates (as launch --tls makes them, plus "bench")
        from gridmpc.runtime.tls import make_certs

        cfg.bus.tls_dir = str(make_certs(out / "tls", cfg.principals() + ["bench"]).resolve())
    if cfg.bus.auth:        # one key set for the run and the watcher (as launch makes it, plus "bench")
        write_keyrings(generate_keyrings(cfg.principals() + ["bench"]), out / "keys")
        cfg.bus.keys_dir = str((out / "keys").resolve())
    cfg.validate()
    watcher = _HeartbeatWatcher(cfg)
    sampler = _CpuSampler()
    try:
        t0 = time.monotonic()
        rc = launch(cfg, progress=False)
        t_end = time.monotonic()
    finally:
        cpu = sampler.close()
        watcher.close()
    res = {"rc": rc, "total_s": t_end - t0, "processes": cfg.processes(), "beats": watcher.beats,
           "bus_samples": watcher.samples, "bus_bytes": watcher.bytes,
           "startup_s": None, "loop_s": None, "shutdown_s": None, "J_omega": None, "cpu_s": cpu}
    if watcher.first_running is not None and watcher.stopped is not None and watcher.first_t < duration:
        res["startup_s"] = watcher.first_running - t0
        # a missed first heartbeat (first_t > 0): scaled to the whole run
        res["loop_s"] = (watcher.stopped - watcher.first_running) * duration / (duration - watcher.first_t)
        res["first_beat_t"] = watcher.first_t
        res["shutdown_s"] = t_end - watcher.stopped
        res["cpu_loop_s"] = sampler.between(watcher.first_running, watcher.stopped)
    summary = out / "summary.json"
    if rc == 0 and summary.exists():
        res["J_omega"] = json.loads(summary.read_text()).get("J_omega")
    if rc != 0:     # the last lines of every non-empty log, read before the tempdir goes
        res["log_tails"] = {log.stem: log.read_text(errors="replace").strip().splitlines()[-2:]
                            for log in sorted((out / "logs").glob("*.log")) if log.stat().st_size}
    return res


def print_end_to_end(inp: dict, dist: dict, duration: float) -> None:
    print(f"\n3. end to end: coord2, paper70 / fault-bus1, {duration:g} s, lockstep, zero latency")
    print(f"   in-process (run_closed_loop): setup {inp['setup_s']:.2f} s, control loop {inp['loop_s']:.2f} s, "
          f"total {inp['total_s']:.2f} s, J_omega {inp['J_omega']:.6e}")
    procs = ", ".join(dist["processes"])
    if dist["rc"] != 0:
        print(f"   distributed ({procs}): launch returned {dist['rc']} after {dist['total_s']:.2f} s")
        for name, tail in dist.get("log_tails", {}).items():
            print(f"   {name}.log: " + " | ".join(line.strip() for line in tail))
        return
    line = f"   distributed ({procs}): total {dist['total_s']:.2f} s"
    if dist["loop_s"] is not None:
        line += (f" = startup {dist['startup_s']:.2f} + control loop {dist['loop_s']:.2f} + "
                 f"shutdown {dist['shutdown_s']:.2f} s")
    print(line + (f", J_omega {dist['J_omega']:.6e}" if dist["J_omega"] is not None else ""))
    if dist["loop_s"] is None:
        print(f"   (no plant heartbeats seen ({dist['beats']}): startup not determined)")
    elif dist.get("first_beat_t"):
        print(f"   (first heartbeat seen at sim t = {dist['first_beat_t']:g} s: control loop scaled to the run)")
    if dist["cpu_s"]:
        print("   CPU per process [s]: " + ", ".join(f"{n} {c:.2f}" for n, c in dist["cpu_s"].items())
              + f" (sum {sum(dist['cpu_s'].values()):.2f})")
    if dist.get("cpu_loop_s"):
        print("   of which in the control loop [s]: " + ", ".join(f"{n} {c:.2f}" for n, c in dist["cpu_loop_s"].items())
              + f" (sum {sum(dist['cpu_loop_s'].values()):.2f})")
    print("   (startup: launch() called -> plant's first heartbeat, i.e. spawn, imports, case and controllers "
          "built in every process, all joined; shutdown: plant's last heartbeat -> launch() returned)")


# ============================================================================ summary

def print_summary(codec: list[dict], rt: dict, inp: dict, dist: dict) -> None:
    print("\nsummary")
    rows = []
    for r in codec:
        rows.append((f"pack+decode {r['label']}", f"{r['enc'].median + r['dec'].median:.1f} us",
                     f"{r['bytes']} B"))
    for label, r in rt["runs"].items():
        rows.append((f"Zenoh round trip, {label}", f"median {r['rtt'].median:.3f} ms",
                     f"p99 {r['rtt'].p99:.3f} ms (target median < {RTT_TARGET_MS:g} ms)"))
    rows.append(("in-process run, control loop / total", f"{inp['loop_s']:.2f} s", f"{inp['total_s']:.2f} s"))
    if dist["rc"] == 0:
        rows.append(("distributed run, total", f"{dist['total_s']:.2f} s", ""))
        if dist["loop_s"] is not None:
            rows.append(("distributed startup / shutdown", f"{dist['startup_s']:.2f} s", f"{dist['shutdown_s']:.2f} s"))
            rows.append(("ratio distributed / in-process, loop", f"{dist['loop_s'] / inp['loop_s']:.2f}",
                         f"(target < {RATIO_TARGET:g})"))
        rows.append(("ratio distributed / in-process, total", f"{dist['total_s'] / inp['total_s']:.2f}",
                     "(startup included)"))
        if dist["cpu_s"]:
            rows.append(("CPU of the processes, sum", f"{sum(dist['cpu_s'].values()):.2f} s",
                         ", ".join(f"{n} {c:.1f}" for n, c in dist["cpu_s"].items())))
    else:
        rows.append(("distributed run", f"failed (rc {dist['rc']})", ""))
    w = max(len(a) for a, _, _ in rows)
    for a, b, c in rows:
        print(f"   {a:{w}s}  {b:>16s}  {c}".rstrip())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer calls and round trips, a 5 s run")
    ap.add_argument("--e2e", action="store_true", help="only part 3 (end to end)")
    ap.add_argument("--duration", type=float, default=None, help="length of the end-to-end run [s]")
    ap.add_argument("--no-auth", dest="no_auth", action="store_true",
                    help="part 3 with message authentication off (bus auth = false), for the ratio without it")
    ap.add_argument("--tls", action="store_true",
                    help="part 3 twice per repetition, over tcp/ and over tls/ with mutual certificates "
                         "(gridmpc launch --tls), interleaved: the control loops side by side")
    ap.add_argument("--repeat", type=int, default=1,
                    help="end-to-end comparisons to run (the summary is of the last; the ratios of all)")
    args = ap.parse_args()
    n_codec, n_trips, n_paced, duration = (3000, 300, 100, 5.0) if args.quick else (20000, 2000, 500, 20.0)
    duration = args.duration or duration
    print(f"bus_speed{' --quick' if args.quick else ''}: python {sys.version.split()[0]}, {os.cpu_count()} cpus")

    codec, rt = [], {"runs": {}}
    if not args.e2e:
        codec = bench_codec(n_codec)
        print_codec(codec, n_codec)

        rt = bench_round_trip(n_trips, n_paced)
        print_round_trip(rt)

        auth = bench_auth(n_codec)
        print_auth(auth, n_codec)

    ratios, tls_ratios = [], []
    for i in range(args.repeat):
        if args.repeat > 1:
            print(f"\n   (end-to-end comparison {i + 1} of {args.repeat})")
        inp = run_in_process(duration)
        sys.stdout.flush()      # launch() reports failures on stderr
        with tempfile.TemporaryDirectory(prefix="bus_speed_") as tmp:
            dist = run_distributed(duration, Path(tmp) / "launch", auth=not args.no_auth)
        print_end_to_end(inp, dist, duration)
        if dist["rc"] == 0 and dist["loop_s"] is not None:
            ratios.append(dist["loop_s"] / inp["loop_s"])
        if args.tls:
            with tempfile.TemporaryDirectory(prefix="bus_speed_") as tmp:
                dtls = run_distributed(duration, Path(tmp) / "launch", auth=not args.no_auth, tls=True)
            print("   the same over TLS (mutual certificates):")
            print_end_to_end(inp, dtls, duration)
            if dtls["rc"] == 0 and dtls["loop_s"] is not None and dist["loop_s"] is not None:
                tls_ratios.append(dtls["loop_s"] / dist["loop_s"])
                print(f"   control loop tls / tcp: {dtls['loop_s']:.2f} / {dist['loop_s']:.2f} s = {tls_ratios[-1]:.2f}; "
                      f"CPU in the loop, all processes: {sum(dtls.get('cpu_loop_s', {}).values()):.2f} / "
                      f"{sum(dist.get('cpu_loop_s', {}).values()):.2f} s")

    print_summary(codec, rt, inp, dist)
    if len(ratios) > 1:
        print(f"   ratio distributed / in-process, loop, {len(ratios)} runs: median {np.median(ratios):.2f}, "
              f"min {min(ratios):.2f}, max {max(ratios):.2f}  ({', '.join(f'{r:.2f}' for r in ratios)})")
    if tls_ratios:
        print(f"   control loop tls / tcp, {len(tls_ratios)} runs: {', '.join(f'{r:.2f}' for r in tls_ratios)}")


if __name__ == "__main__":
    main()
