"""Where a run's set-up time goes, part by part, in a fresh interpreter; and time to first result of
``gridmpc compare``.

Parts (wall seconds, in the order a ``gridmpc compare`` meets them): imports (numpy, scipy, piqp, the
project's plant and controller modules, numba through the compiled step, matplotlib through the
figures), case + power system (its power flow), the plant simulator (the compiled kernel's cache
load), building each scheme's controllers (area cases and their power flows, linearization,
discretization, QP set-up), the 20 s loops and writing the results (CSV, JSON, figure).

Then ``python -m gridmpc.cli compare`` is run as a user runs it: time to the first scheme's
``summary.json`` (first result) and to the end.

    .venv/bin/python benchmarks/setup_cost.py [--case paper70] [--areas paper70-2areas] [--no-compare]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PARTS = r'''
import json, sys, time, logging
T = {}
t = time.perf_counter()
def mark(name):
    global t
    now = time.perf_counter(); T[name] = T.get(name, 0.0) + now - t; t = now
logging.disable(logging.WARNING)
import gridmpc  # as the CLI does first: sets the BLAS threads before numpy loads
import numpy; mark("import numpy")
import scipy.linalg; mark("import scipy.linalg")
import piqp; mark("import piqp")
from plant.case import load_case; from plant.system import PowerSystem; from plant.scenario import load_scenario
mark("import plant")
from area_controller.build import build_controllers; from gridmpc.runner import run_closed_loop
mark("import controllers, runner")
from gridmpc.commands import write_run
mark("import commands")
case, areas, scenario, duration = sys.argv[1:5]
ps = PowerSystem(load_case(case)); sc = load_scenario(scenario); mark("case, power system")
import plant.jit as jit; mark("import numba (plant.jit)")
from plant.simulator import Simulator
Simulator(ps, sc, step=0.005); mark("simulator (compiled kernel load)")
import matplotlib; import matplotlib.pyplot; mark("import matplotlib")
from pathlib import Path
import tempfile
out = Path(tempfile.mkdtemp())
for scheme in ("none", "central", "implicit", "coord1", "coord2"):
    b = build_controllers(ps, scheme, areas); mark(f"build {scheme}")
    res = run_closed_loop(ps, sc, scheme, float(duration), areas=areas, bundles=b); mark(f"loop {scheme}")
    write_run(out / scheme, res); mark(f"write {scheme}")
print(json.dumps(T))
'''


def parts(case, areas, scenario, duration) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", PARTS, case, areas, scenario, str(duration)], env=env,
                         capture_output=True, text=True, cwd=ROOT, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare_first_result(case, areas, scenario, duration, first_only=False) -> tuple[float, float, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        p = subprocess.Popen([sys.executable, "-m", "gridmpc.cli", "compare", "--case", case, "--areas", areas,
                              "--scenario", scenario, "--duration", str(duration), "--out", d, "-q"],
                             env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        first = None
        while p.poll() is None:
            if first is None and (Path(d) / "none" / "summary.json").exists():
                first = time.perf_counter() - t0
                if first_only:
                    p.terminate()
                    p.wait()
                    return first, float("nan"), ""
            time.sleep(0.01)
        total = time.perf_counter() - t0
        log = p.stdout.read()
        if p.returncode != 0:
            raise SystemExit(f"gridmpc compare failed:\n{log}")
    return first if first is not None else total, total, log


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="paper70")
    ap.add_argument("--areas", default="paper70-2areas")
    ap.add_argument("--scenario", default="fault-bus1")
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--no-compare", action="store_true")
    ap.add_argument("--first-only", action="store_true", help="stop gridmpc compare at its first result")
    ap.add_argument("--no-parts", action="store_true", help="only time gridmpc compare")
    a = ap.parse_args(argv)
    load = os.getloadavg()[0]
    T = {} if a.no_parts else parts(a.case, a.areas, a.scenario, a.duration)
    if T:
        print(f"set-up parts, {a.case} / {a.areas} / {a.scenario}, fresh interpreter (load average {load:.1f}):")
    for k, v in T.items():
        print(f"  {k:36s} {v:7.3f} s")
    if T:
        setup = sum(v for k, v in T.items() if not k.startswith(("loop", "write")))
        print(f"  {'set-up (all but loops and writing)':36s} {setup:7.3f} s")
        print(f"  {'loops':36s} {sum(v for k, v in T.items() if k.startswith('loop')):7.3f} s")
        print(f"  {'writing (CSV, JSON, figure)':36s} {sum(v for k, v in T.items() if k.startswith('write')):7.3f} s")
    if not a.no_compare:
        first, total, _ = compare_first_result(a.case, a.areas, a.scenario, a.duration, a.first_only)
        print(f"gridmpc compare --case {a.case}: first result (none/summary.json) after {first:.2f} s"
              + ("" if a.first_only else f", all five schemes and the comparison after {total:.2f} s")
              + f" (load average {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
