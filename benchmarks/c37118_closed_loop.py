"""J_omega of coord2 on fault-bus1 in real time, fed by the bus and by C37.118.2 streams.

Runs ``gridmpc launch --clock realtime`` alternately with the WAMS fed by the plant's bus frames and
by the plant's C37.118.2 server (``--c37118-serve P --c37118-source P`` on 127.0.0.1), ``--repeat``
times each, and prints J_omega of every run with the plant's "behind" count (PMU intervals it
could not keep up with the wall clock: a run with many of them measures the machine's load, not the
stream).

    python benchmarks/c37118_closed_loop.py [--duration 20] [--repeat 2] [--speed 1] [--out out/c37bench]

For reference, the lockstep run (no real-time noise) of the same case: ``gridmpc launch`` (coord2,
fault-bus1) gives the J_omega of ``gridmpc run``.
"""
from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

from gridmpc.runtime.launcher import free_ports, launch
from gridmpc.runtime.runconfig import RunConfig


def run(out: Path, duration: float, c37: bool, speed: float = 1.0) -> tuple[float, int] | None:
    cfg = RunConfig()
    cfg.run.out = str(out)
    cfg.run.clock, cfg.run.duration, cfg.run.speed = "realtime", duration, speed
    if c37:
        # the stream's port and the bus endpoints from one batch: distinct ports
        names = cfg.processes() + ["launcher"]
        *bus, port = free_ports(len(names) + 1)
        cfg.bus.endpoints = {n: f"tcp/127.0.0.1:{p}" for n, p in zip(names, bus)}
        cfg.wams.source, cfg.wams.c37118_source = "c37118", [f"127.0.0.1:{port}"]
        cfg.wams.c37118_serve = f"127.0.0.1:{port}"
    if launch(cfg.validate(), progress=False) != 0:
        print(f"launch failed (see {out}/logs): on a loaded machine a real-time run can fall behind far "
              f"enough to lose the grid", flush=True)
        return None
    s = json.loads((out / "summary.json").read_text())
    return s["J_omega"], int(s["processes"]["plant"].get("behind", 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default="out/c37bench")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="simulated seconds per wall second (below 1 on a loaded machine keeps the plant on time)")
    a = ap.parse_args()
    res = {"bus": [], "c37118": []}
    for i in range(a.repeat):
        for kind in res:
            got = run(Path(a.out) / f"{kind}{i}", a.duration, kind == "c37118", a.speed)
            if got is None:
                continue
            j, behind = got
            res[kind].append(j)
            print(f"{kind:7s} run {i}: J_omega = {j:.4e} pu^2 s (plant behind the wall clock {behind} times)", flush=True)
    for kind, js in res.items():
        if not js:
            continue
        print(f"{kind:7s}: J_omega median {statistics.median(js):.4e}, min {min(js):.4e}, max {max(js):.4e}")


if __name__ == "__main__":
    main()
