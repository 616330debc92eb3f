"""The scale table: 16 machines / 2 and 5 areas (paper70), 48 / 5 and 10 areas (npcc48), one run each,
same machine: states and QP variables per area and central, QP median / p99 per area (pooled over
the areas) and central, the in-process 20 s closed-loop wall time (coord2), the distributed lockstep
wall time of the same run (one OS process per area, zero latency; control loop only, from the
plant's heartbeats) and its ratio to the in-process loop, and the messages and bytes on the bus per
control period (every sample on the run's keys, counted by a subscriber of its own).
Targets on npcc48: area QP p99 < 1 ms, central < 5 ms, in-process 20 s loop < 5 s.

    .venv/bin/python benchmarks/scale_table.py [--duration 20] [--only npcc48-5areas ...] [--no-distributed]
"""
from __future__ import annotations

import argparse
import logging
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))
logging.disable(logging.WARNING)

import gridmpc  # noqa: E402,F401  (single-threaded BLAS, as every gridmpc process)
from bus_speed import run_distributed, run_in_process  # noqa: E402

ROWS = [  # (label, case, areas, scenario, estimator)
    ("16 / 2", "paper70", "paper70-2areas", "fault-bus1", "boundary"),
    ("16 / 5", "paper70", "paper70-5areas", "fault-bus1", "coi"),
    ("48 / 5", "npcc48", "npcc48-5areas", "npcc48-slg-111", "coi"),
    ("48 / 10", "npcc48", "npcc48-10areas", "npcc48-slg-111", "coi"),
]


def pct(ts) -> str:
    ts = np.asarray(ts) * 1e3
    return f"{np.median(ts):.3f} / {np.percentile(ts, 99):.3f}" if ts.size else "-"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--only", nargs="*", help="area configurations to run (default: all four)")
    ap.add_argument("--no-distributed", action="store_true")
    a = ap.parse_args(argv)
    head = ("| machines / areas | states per area (central) | QP vars per area (central) | area QP median / p99 [ms] "
            "| central QP median / p99 [ms] | in-process 20 s loop [s] | distributed loop [s] | ratio "
            "| messages / bytes per period |")
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for label, case, areas, scenario, est in ROWS:
        if a.only and areas not in a.only:
            continue
        cen = run_in_process(a.duration, case, areas, scenario, est, scheme="central")["result"]
        inp = run_in_process(a.duration, case, areas, scenario, est, scheme="coord2")
        res = inp["result"]
        st = [b.model.n for b in res.bundles]
        nv = [b.mpc.qp.pred.n_var for b in res.bundles]
        area_t = np.concatenate([b.mpc.solve_times for b in res.bundles])
        cb = cen.bundles[0]
        dist_s = ratio = msgs = "-"
        if not a.no_distributed:
            with tempfile.TemporaryDirectory() as d:
                dist = run_distributed(a.duration, Path(d), case, areas, scenario, est, scheme="coord2")
            if dist["rc"] == 0 and dist["loop_s"]:
                periods = a.duration / 0.1
                dist_s, ratio = f"{dist['loop_s']:.2f}", f"{dist['loop_s'] / inp['loop_s']:.2f}"
                msgs = f"{dist['bus_samples'] / periods:.0f} / {dist['bus_bytes'] / periods / 1e3:.1f} kB"
            else:
                dist_s = f"failed (rc {dist['rc']})"
        lines.append(f"| {label} ({areas}, {est}) | {min(st)}-{max(st)} ({cb.model.n}) | {min(nv)}-{max(nv)} "
                     f"({cb.mpc.qp.pred.n_var}) | {pct(area_t)} | {pct(cb.mpc.solve_times)} | {inp['loop_s']:.2f} "
                     f"| {dist_s} | {ratio} | {msgs} |")
        print(lines[-1], flush=True)
    print(f"\nscheme coord2 (QP times: coord2's areas, central's own run), {a.duration:g} s, load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
