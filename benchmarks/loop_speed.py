"""The in-process closed loop's wall time and where it goes: one `run_closed_loop` (default: npcc48,
5 areas, coord2, npcc48-slg-111, 20 s, the exact own state), its loop wall and CPU time (set-up
and summary excluded; on a shared machine the CPU time is the figure that does not depend on the
other jobs), the plant simulator's share, the machine's load average before and after; with
``--profile`` the loop under cProfile (the top functions by own time, and by cumulative time;
``--profile-out`` keeps the stats); with ``--parts`` the CPU time of the loop's parts (the
plant's integration, the PMU readings and the bank's measurement, the controllers, their MPC
step and QP, their reading rules and state estimators), by timing those calls. Target on npcc48:
the 20 s loop below 5 s.

    .venv/bin/python benchmarks/loop_speed.py [--case npcc48 --areas npcc48-5areas --scenario npcc48-slg-111]
        [--scheme coord2] [--duration 20] [--state ideal] [--repeat 2] [--profile [N]] [--parts]
"""
from __future__ import annotations

import argparse
import cProfile
import io
import logging
import os
import platform
import pstats
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

import gridmpc  # noqa: E402,F401  (single-threaded BLAS, as every gridmpc process)


PARTS = [  # (module, class, method, label): calls timed with --parts (nested ones counted in both)
    ("plant.simulator", "Simulator", "advance", "plant integration (Simulator.advance)"),
    ("gridmpc.driver", "PlantDriver", "read", "PMU readings (PlantDriver.read)"),
    ("wams.pmubank", "PMUBank", "measure", "  of which the bank's measurement"),
    ("gridmpc.control", "ControllerRuntime", "step", "controllers (ControllerRuntime.step)"),
    ("area_controller.schemes", "MPCController", "step", "  MPC step"),
    ("area_controller.qp", "MPCQP", "solve", "    of which the QP"),
    ("gridmpc.control", "ControllerRuntime", "tie_phasors", "  tie readings and their rules"),
    ("gridmpc.control", "ControllerRuntime", "feed", "  own-state estimation from PMUs (feed)"),
    ("area_controller.dse", "AreaDSE", "step", "    of which the units' estimators"),
]


def _time_parts(acc: dict) -> None:
    """Wrap the PARTS' methods so that each adds its CPU time to ``acc[label]``."""
    import importlib

    def wrap(cls, name, label):
        f = getattr(cls, name)

        def timed(*a, **k):
            c = time.process_time()
            try:
                return f(*a, **k)
            finally:
                acc[label] = acc.get(label, 0.0) + time.process_time() - c
        setattr(cls, name, timed)

    for mod, cls, name, label in PARTS:
        wrap(getattr(importlib.import_module(mod), cls), name, label)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", default="npcc48")
    ap.add_argument("--areas", default="npcc48-5areas")
    ap.add_argument("--scenario", default="npcc48-slg-111")
    ap.add_argument("--estimator", default="coi")
    ap.add_argument("--scheme", default="coord2")
    ap.add_argument("--state", default="ideal", choices=("ideal", "pmu"))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--repeat", type=int, default=2, help="loops timed (the controllers are built once)")
    ap.add_argument("--profile", type=int, nargs="?", const=25, default=None, metavar="N",
                    help="profile the last loop, print the top N functions")
    ap.add_argument("--profile-out", help="write the profile's stats to this file (pstats)")
    ap.add_argument("--parts", action="store_true", help="CPU time of the loop's parts (last loop)")
    a = ap.parse_args(argv)

    from area_controller.build import build_controllers
    from area_controller.schemes import MPCSettings
    from gridmpc.runner import run_closed_loop
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    ps = PowerSystem(load_case(a.case))
    sc = load_scenario(a.scenario)
    settings = MPCSettings().validate()
    kw = dict(areas=a.areas, settings=settings, estimator=a.estimator, state=a.state)
    bundles = build_controllers(ps, a.scheme, a.areas, settings, estimator=a.estimator, state=a.state)
    run_closed_loop(ps, sc, a.scheme, 3.0, bundles=bundles, **kw)     # warm: kernel cache, first solves, imports
    print(f"machine: {_cpu_model()}, {os.cpu_count()} cores; "
          f"load average before: {os.getloadavg()[0]:.1f}")
    print(f"{a.case} / {a.areas} / {a.scheme} / {a.scenario} / state {a.state}, {a.duration:g} s")
    walls, cpus = [], []
    acc: dict = {}
    if a.parts:
        _time_parts(acc)
    for i in range(a.repeat):
        prof = cProfile.Profile() if a.profile and i == a.repeat - 1 else None
        if prof:
            prof.enable()
        acc.clear()
        c0 = time.process_time()
        res = run_closed_loop(ps, sc, a.scheme, a.duration, bundles=bundles, **kw)
        c_all = time.process_time() - c0
        if prof:
            prof.disable()
        walls.append(res.wall_s)
        cpus.append(res.cpu_s)
        print(f"  loop {i + 1}: wall {res.wall_s:.2f} s, CPU {res.cpu_s:.2f} s (with the summary {c_all:.2f} s; "
              f"plant simulator wall {res.sim.wall:.2f} s), "
              f"J_omega {res.summary['J_omega']:.6e}{' (profiled)' if prof else ''}")
    print(f"loop wall [s]: min {min(walls):.2f}, max {max(walls):.2f}; CPU [s]: min {min(cpus):.2f}, "
          f"max {max(cpus):.2f}; "
          f"load average after: {os.getloadavg()[0]:.1f}")
    if a.parts:
        print("CPU time of the parts, last loop [s]:")
        for _m, _c, _n, label in PARTS:
            if label in acc:
                print(f"  {label:45s} {acc[label]:.3f}")
    if a.profile:
        if a.profile_out:
            prof.dump_stats(a.profile_out)
        for key in ("tottime", "cumulative"):
            s = io.StringIO()
            pstats.Stats(prof, stream=s).sort_stats(key).print_stats(a.profile)
            print(s.getvalue())


if __name__ == "__main__":
    main()
