"""Wall seconds per simulated second of the 20 s fault-bus1 run, on data16m and paper70, with PST's
step schedule (capped at a case's max_step: paper70 10 ms) and a uniform 5 ms step (plus 10 ms).
Target: <= 0.01 s per simulated second. Each configuration is timed with the compiled step
(plant/jit.py, when numba is installed) and with the numpy path alone, in the same run; the last
columns give the share of steps the compiled step did and the speed-up.

    .venv/bin/python benchmarks/plant_speed.py [--repeat 3]

A second table times PST files of the archive (../shared/cases/pst_archive, skipped without it) on
their own disturbance and step schedule (sw_con), 10 s: d2a_sub (4 machines), data16m (16) and
datanp48 (48 machines, 140 buses; PST in Octave: 7.6 s for these 10 s on this kind of machine). Its
last columns, wall microseconds per Heun stage and per stage and machine, show how the cost of a
step grows with the machine count.

A third table (``--devices-only`` for it alone) times the archive files with the devices the compiled
step covers since issue 10 (SVCs, ST3 and DC2 exciters, DC exciters without TA, power-input PSSs, load
modulation, induction motors and generators, a motor start) on their own disturbance and
schedule, compiled step against the numpy path: what covering those devices in the compiled step
bought. A file whose run stops (d19jlm loses synchronism under its fault) is timed up to the stop.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from plant import jit  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.linearize import heun_step_limit, linearize  # noqa: E402
from plant.pst_reader import read_pst_scenario  # noqa: E402
from plant.errors import SimulationError  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402
from plant.simulator import Simulator  # noqa: E402
from plant.system import PowerSystem  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--archive-only", action="store_true", help="only the PST archive tables")
    ap.add_argument("--devices-only", action="store_true", help="only the network-device table")
    args = ap.parse_args()
    if args.devices_only:
        devices(args.repeat)
        return
    if args.archive_only:
        archive(args.repeat)
        devices(args.repeat)
        return
    sc = load_scenario("fault-bus1")
    print(f"{'case':10s} {'schedule':12s} {'steps':>6s} {'states':>6s} {'wall [s]':>9s} {'s/sim-s':>9s} "
          f"{'us/stage':>9s} {'numpy s/sim-s':>14s} {'compiled':>9s} {'speed-up':>9s}")
    for name in ("data16m", "paper70"):
        ps = PowerSystem(load_case(name))
        for label, kw in (("pst-steps", {"pst_steps": True}), ("uniform 5ms", {"step": 0.005}),
                          ("uniform 10ms", {"step": 0.01})):
            best = {}
            share = 0.0
            try:
                for use in (True, False):
                    for _ in range(args.repeat):
                        sim = Simulator(ps, sc, jit=use, **kw)
                        t0 = time.perf_counter()
                        sim.run(args.duration)
                        w = time.perf_counter() - t0
                        best[use] = min(w, best.get(use, w))
                        steps = sim.n_steps
                        if use and sim.kernel is not None:
                            share = sim.kernel.steps / steps
            except SimulationError as exc:
                h_max, lam = heun_step_limit(np.linalg.eigvals(linearize(ps).A))
                print(f"{name:10s} {label:12s} diverged at t = {sim.t:.2f} s ({exc}); Heun's stability "
                      f"limit for this case is {h_max * 1e3:.1f} ms (eigenvalue {lam.real:.1f} s^-1)")
                continue
            b = best[True]
            print(f"{name:10s} {label:12s} {steps:6d} {ps.n_states:6d} {b:9.3f} {b / args.duration:9.4f} "
                  f"{b / steps / 2 * 1e6:9.1f} {best[False] / args.duration:14.4f} {100 * share:8.1f}% "
                  f"{best[False] / b:9.2f}")
    if not jit.enabled():
        print("numba is not installed (or GRIDMPC_JIT=0): both columns are the numpy path")
    print("(best of", args.repeat, "runs; PST in Octave: 0.47 s per simulated second, ANDES 0.12-0.32)")
    archive(args.repeat)
    devices(args.repeat)


PST_OCTAVE_S = {"datanp48": 7.6}   # PST 3 in GNU Octave, 10 s of the file's own run, this kind of machine
ARCHIVE = (Path(os.environ.get("GRIDMPC_SHARED") or Path(__file__).resolve().parents[2] / "shared")
           / "cases" / "pst_archive")   # GRIDMPC_SHARED names the shared folder from elsewhere (a worktree)


def archive(repeat: int, duration: float = 10.0) -> None:
    if not ARCHIVE.is_dir():
        print(f"\n{ARCHIVE} not available: PST archive cases skipped")
        return
    print(f"\nPST files, their own sw_con disturbance and step schedule, {duration:g} s:")
    print(f"{'file':12s} {'machines':>8s} {'buses':>6s} {'steps':>6s} {'wall [s]':>9s} {'numpy [s]':>10s} "
          f"{'compiled':>9s} {'us/stage':>9s} {'us/stage/mac':>13s} {'vs PST':>8s}")
    for name in ("d2a_sub", "data16m", "datanp48"):
        path = ARCHIVE / f"{name}.m"
        ps = PowerSystem(load_case(path))
        sc = read_pst_scenario(path)
        best, share = {}, 0.0
        for use in (True, False):
            for _ in range(repeat):
                sim = Simulator(ps, sc, jit=use, pst_steps=True)
                t0 = time.perf_counter()
                sim.run(duration)
                w = time.perf_counter() - t0
                best[use] = min(w, best.get(use, w))
                steps = sim.n_steps
                if use and sim.kernel is not None:
                    share = sim.kernel.steps / steps
        b = best[True]
        us = b / steps / 2 * 1e6
        pst = PST_OCTAVE_S.get(name)
        print(f"{name:12s} {ps.mac.n:8d} {ps.case.n('bus'):6d} {steps:6d} {b:9.3f} {best[False]:10.3f} "
              f"{100 * share:8.1f}% {us:9.1f} {us / ps.mac.n:13.2f} "
              f"{'' if pst is None else f'{pst / b:7.0f}x':>8s}")


DEVICE_FILES = {"d2a_dce": "SVC", "d2a_dcem": "SVC", "datasmib_svc": "SVC, ST3", "data2a": "SVC, ST3, DC2",
                "datasmib": "ST3", "d2a_pssd": "ST3, DC2", "datasmib_tcsc": "ST3, TCSC",
                "d2a_pss": "power-input PSS", "data50m": "DC without TA",
                "d19jlm": "load modulation",
                "d2aload": "motor", "data3m9b": "2 motors", "da3m9bst": "motor start", "data3mIg": "induction gen."}


def devices(repeat: int, duration: float = 10.0) -> None:
    from plant.errors import RunStopped

    if not ARCHIVE.is_dir():
        print(f"\n{ARCHIVE} not available: network-device cases skipped")
        return
    print(f"\nPST files with network devices, their own sw_con disturbance and schedule (at most {duration:g} s):")
    print(f"{'file':12s} {'devices':16s} {'sim [s]':>7s} {'steps':>6s} {'compiled [s]':>12s} {'numpy [s]':>10s} "
          f"{'compiled':>9s} {'speed-up':>9s}")
    for name, what in DEVICE_FILES.items():
        path = ARCHIVE / f"{name}.m"
        ps = PowerSystem(load_case(path))
        sc = read_pst_scenario(path)
        if sc is None:
            print(f"{name:12s} {what:16s} no sw_con: nothing to time")
            continue
        best, share, t_end = {}, 0.0, 0.0
        for use in (True, False):
            for _ in range(repeat):
                sim = Simulator(ps, sc, jit=use, pst_steps=True)
                t0 = time.perf_counter()
                try:
                    sim.run(min(duration, sc.duration))
                except RunStopped:
                    pass
                w = time.perf_counter() - t0
                best[use] = min(w, best.get(use, w))
                steps, t_end = sim.n_steps, sim.t
                if use and sim.kernel is not None:
                    share = sim.kernel.steps / steps
        b = best[True]
        print(f"{name:12s} {what:16s} {t_end:7.2f} {steps:6d} {b:12.3f} {best[False]:10.3f} {100 * share:8.1f}% "
              f"{best[False] / b:9.1f}")


if __name__ == "__main__":
    main()
