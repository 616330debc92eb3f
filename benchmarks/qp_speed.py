"""QP solve times per controller (median, p99) and the wall time of one 20 s closed-loop run per scheme.
Targets: p99 < 1 ms for an area QP, < 2 ms for the central one; a 20 s closed-loop run < 2 s.

    .venv/bin/python benchmarks/qp_speed.py
"""
from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
logging.disable(logging.WARNING)

from area_controller.build import build_controllers  # noqa: E402
from gridmpc.runner import run_closed_loop  # noqa: E402
from plant.case import load_case  # noqa: E402
from plant.scenario import load_scenario  # noqa: E402
from plant.system import PowerSystem  # noqa: E402


def main():
    ps = PowerSystem(load_case("paper70"))
    sc = load_scenario("fault-bus1")
    print(f"{'scheme':9s} {'controller':10s} {'vars':>5s} {'states':>6s} {'median ms':>10s} {'p99 ms':>8s} "
          f"{'build s':>8s} {'run s':>7s}")
    for scheme in ("none", "central", "implicit", "coord1", "coord2"):
        t0 = time.perf_counter()
        bundles = build_controllers(ps, scheme, "paper70-2areas")
        build = time.perf_counter() - t0
        res = run_closed_loop(ps, sc, scheme, 20.0, bundles=bundles)
        if not bundles:
            print(f"{scheme:9s} {'-':10s} {'-':>5s} {'-':>6s} {'-':>10s} {'-':>8s} {build:8.2f} {res.wall_s:7.2f}")
        for b in bundles:
            ts = np.asarray(b.mpc.solve_times) * 1e3
            print(f"{scheme:9s} {b.name:10s} {b.mpc.qp.pred.n_var:5d} {b.model.n:6d} {np.median(ts):10.3f} "
                  f"{np.percentile(ts, 99):8.3f} {build:8.2f} {res.wall_s:7.2f}")


if __name__ == "__main__":
    main()
