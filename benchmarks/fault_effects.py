"""Effect of each injected fault on the closed loop: J_omega and J_tie of a distributed coord2 run
(gridmpc launch, lockstep, zero latency) on paper70 / fault-bus1, one fault per run, applied during
the post-fault swing, against the same run without it and against the PSSs alone ("none").

For grid faults "none" sees the same grid faults (in-process run with the scenario's [[inject]]).
"retained" is the share of coord2's improvement over "none" that survives the fault:
(J_none - J) / (J_none - J_coord2). Prints a table; takes a few minutes (one launch per row).

    .venv/bin/python benchmarks/fault_effects.py [--duration 20] [--only pmu_dropout,proc_kill]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


# label -> [[inject]] rows (TOML); all during the swing that follows the bus-1 fault
FAULTS = {
    "none of these (coord2)": "",
    "bus_fault bus 1, 50 ms, at 5 s": 'at = 5.0\nkind = "bus_fault"\nbus = 1\nduration = 0.05',
    "line_trip 1-27 at 1 s, reclose 1 s later": 'at = 1.0\nkind = "line_trip"\nline = "1-27"\nduration = 1.0',
    "gen_trip G1 at 5 s": 'at = 5.0\nkind = "gen_trip"\ngen = 1',
    "load_step bus 20 +2 pu at 5 s": 'at = 5.0\nkind = "load_step"\nbus = 20\ndP = 2.0',
    "pmu_dropout A1 all PMUs 1 s": 'at = 1.0\nkind = "pmu_dropout"\narea = "A1"\npmu = "*"\nduration = 1.0',
    "pmu_dropout A2 state 1 s": 'at = 1.0\nkind = "pmu_dropout"\narea = "A2"\npmu = "STATE"\nduration = 1.0',
    "pmu_freeze A1 state 1 s": 'at = 1.0\nkind = "pmu_freeze"\narea = "A1"\npmu = "STATE"\nduration = 1.0',
    "pmu_freeze A2 B27 1 s": 'at = 1.0\nkind = "pmu_freeze"\narea = "A2"\npmu = "B27"\nduration = 1.0',
    "pmu_noise A1 all 1 % 2 s": 'at = 1.0\nkind = "pmu_noise"\narea = "A1"\npmu = "*"\nvalue = 0.01\nduration = 2.0',
    "pmu_bias A2 B27 +0.05 pu 2 s": 'at = 1.0\nkind = "pmu_bias"\narea = "A2"\npmu = "B27"\nvalue = 0.05\nduration = 2.0',
    "pmu_value A2 B2 = 1e4 1 s": 'at = 1.0\nkind = "pmu_value"\narea = "A2"\npmu = "B2"\nvalue = 1e4\nduration = 1.0',
    "pmu_nan A1 B1 1 s": 'at = 1.0\nkind = "pmu_nan"\narea = "A1"\npmu = "B1"\nduration = 1.0',
    "pmu_timestamp A1 all +0.4 s 1 s": 'at = 1.0\nkind = "pmu_timestamp"\narea = "A1"\npmu = "*"\nvalue = 0.4\nduration = 1.0',
    "net_latency A1 +300 ms 1 s": 'at = 1.0\nkind = "net_latency"\narea = "A1"\nvalue = 300.0\nduration = 1.0',
    "net_loss A2 meas 50 % 2 s": 'at = 1.0\nkind = "net_loss"\narea = "A2"\nvalue = 0.5\nduration = 2.0\npath = "meas"',
    "net_partition A1 1 s": 'at = 1.0\nkind = "net_partition"\narea = "A1"\nduration = 1.0',
    "proc_kill A1 at 1 s": 'at = 1.0\nkind = "proc_kill"\nprocess = "A1"',
    "proc_kill A1 and A2 at 1 s": 'at = 1.0\nkind = "proc_kill"\nprocess = "A1"\n[[inject]]\nat = 1.0\nkind = "proc_kill"\nprocess = "A2"',
    "proc_hang A2 1 s": 'at = 1.0\nkind = "proc_hang"\nprocess = "A2"\nduration = 1.0',
    "proc_restart A1 at 1 s": 'at = 1.0\nkind = "proc_restart"\nprocess = "A1"',
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--only", default="", help="comma-separated substrings of the rows to run")
    args = ap.parse_args()

    from gridmpc.runtime.launcher import launch
    from gridmpc.runtime.runconfig import RunConfig
    from gridmpc.runner import run_closed_loop
    from plant.case import load_case
    from plant.scenario import load_scenario
    from plant.system import PowerSystem

    ps = PowerSystem(load_case("paper70"))
    rows = [(k, v) for k, v in FAULTS.items() if not args.only or any(s in k for s in args.only.split(","))]
    tmp = Path(tempfile.mkdtemp(prefix="fault_effects_"))
    ref = None
    out = []
    print(f"fault_effects: coord2, paper70 / fault-bus1, {args.duration:g} s, distributed lockstep; runs in {tmp}")
    for i, (label, inject) in enumerate(rows):
        sc = tmp / f"s{i}.toml"
        sc.write_text(f'extends = "fault-bus1"\nname = "s{i}"\nduration = {args.duration}\n'
                      + (f"[[inject]]\n{inject}\n" if inject else ""))
        cfg = RunConfig()
        cfg.run.out = str(tmp / f"r{i}")
        cfg.run.scenario = str(sc)
        cfg.run.duration = args.duration
        cfg.run.timeout_s = 2.0
        w0 = time.perf_counter()
        rc = launch(cfg.validate(), progress=False)
        wall = time.perf_counter() - w0
        if rc != 0:
            print(f"  {label}: launch returned {rc} (see {cfg.run.out}/logs)")
            continue
        s = json.loads((tmp / f"r{i}" / "summary.json").read_text())
        none = run_closed_loop(ps, load_scenario(sc), "none", args.duration).summary
        if ref is None and not inject:
            ref = s
        out.append((label, s["J_omega"], s["J_tie"], none["J_omega"], none["J_tie"], wall))
        print(f"  {label:42s} J_omega {s['J_omega']:.4e}  J_tie {s['J_tie']:.4f}  (none {none['J_omega']:.4e}) "
              f"wall {wall:.1f} s", flush=True)
    if ref is None:
        return 0
    j0, t0 = ref["J_omega"], ref["J_tie"]
    print()
    print(f"{'fault':42s} {'J_omega':>11s} {'vs coord2':>9s} {'vs none':>8s} {'retained':>8s} {'J_tie':>8s} {'vs coord2':>9s}")
    for label, j, jt, jn, jnt, _ in out:
        ret = (jn - j) / (jn - j0) if jn > j0 else float("nan")
        print(f"{label:42s} {j:11.4e} {j / j0:9.3f} {j / jn:8.3f} {100 * ret:7.1f}% {jt:8.4f} {jt / t0:9.3f}")
    print("(grid-fault rows: 'none' saw the same grid faults; 'retained' compares with coord2 without them)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
