"""Wall seconds per simulated second of the 20 s fault-bus1 run, on data16m and paper70, with PST's
step schedule (capped at a case's max_step: paper70 10 ms) and a uniform 5 ms step (plus 10 ms).
Target: <= 0.01 s per simulated second. Each configuration is timed with the compiled step
(plant/jit.py, when numba is installed) and with the numpy path alone, in the same run; the last
columns give the share of steps the compiled step did and the speed-up.

    .venv/bin/python benchmarks/plant_speed.py [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from plant import jit  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.linearize import heun_step_limit, linearize  # noqa: E402
from plant.errors import SimulationError  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402
from plant.simulator import Simulator  # noqa: E402
from plant.system import PowerSystem  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    args = ap.parse_args()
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


if __name__ == "__main__":
    main()
